"""Checks of a recording as the Rerun viewer will read it: the blueprint stored in the file, each
view's query expressions, and the entities they match by Rerun's own rules.

A view whose expressions match nothing opens empty ("Does not match any entity"): that is a
defect of the recording, not of the data, and no amount of data checking finds it. The matching
is Rerun's (``rerun.chunk`` filters with the viewer's entity-path-filter syntax), never a copy of
it here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .rerun_sdk import RrdReader


@dataclass(frozen=True)
class ViewQuery:
    name: str
    kind: str  # "TimeSeries", "2D", ...
    origin: str
    expressions: tuple[str, ...]  # as stored: "+ /path/**", "- /path"


def view_queries(rrd: Path) -> list[ViewQuery]:
    """Every view of the blueprint stored in ``rrd`` (the default blueprint the viewer opens)."""
    reader = RrdReader(rrd)
    blueprints = reader.blueprints()
    if not blueprints:
        raise ValueError(f"{rrd}: no blueprint in the file")
    fields: dict[str, dict[str, object]] = {}
    wanted = {
        "ViewContents:query": "query",
        "ViewBlueprint:display_name": "name",
        "ViewBlueprint:space_origin": "origin",
        "ViewBlueprint:class_identifier": "kind",
    }
    for chunk in reader.stream(store=blueprints[0]).to_chunks():
        parts = str(chunk.entity_path).strip("/").split("/")
        if len(parts) < 2 or parts[0] != "view":
            continue
        batch = chunk.to_record_batch()
        for column, key in wanted.items():
            if column in batch.schema.names:
                values = [v for v in batch.column(column).to_pylist() if v is not None]
                if values:
                    fields.setdefault(parts[1], {})[key] = values[-1]

    def one(f: dict[str, object], key: str) -> str:
        v = f.get(key, "")
        return str(v[0] if isinstance(v, list) and v else v or "")

    out = []
    for f in fields.values():
        query = f.get("query") or []
        out.append(ViewQuery(one(f, "name"), one(f, "kind"), one(f, "origin"), tuple(str(q) for q in query)))  # type: ignore[union-attr]
    return sorted(out, key=lambda v: v.name)


def _matches(rrd: Path, expression: str, *, temporal: bool) -> int:
    """Entities of the recording (not its properties) that ``expression`` takes in; with
    ``temporal``, only entities with data on a timeline (a plot needs more than a style)."""
    stream = RrdReader(rrd).stream().filter(content=[expression])
    paths = {
        str(c.entity_path)
        for c in stream.to_chunks()
        if not str(c.entity_path).startswith("/__properties") and (not temporal or not c.is_static)
    }
    return len(paths)


def empty_views(rrd: Path) -> list[str]:
    """One line per view, or per include expression of a view, that matches no logged entity."""
    problems = []
    for view in view_queries(rrd):
        includes = []
        for expr in view.expressions:
            body = expr.strip()
            if body.startswith("-"):
                continue
            body = body.lstrip("+").strip().replace("$origin", view.origin or "/")
            includes.append(body)
        if not includes:
            problems.append(f"view {view.name!r} ({view.kind}) has no include expression")
        for body in includes:
            if _matches(rrd, body, temporal=view.kind == "TimeSeries") == 0:
                problems.append(f"view {view.name!r} ({view.kind}): {body!r} matches no entity")
    return problems
