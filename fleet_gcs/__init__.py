"""fleet_gcs: the ground-control supervisor (launch, orders, ground stations, review)."""


def package_version() -> str:
    """The installed distribution's version (pyproject.toml), or "unknown" from a bare checkout."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("usv-swarm-sitl")
    except PackageNotFoundError:
        return "unknown"
