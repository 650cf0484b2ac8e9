"""mmppi: Multi-Modal MPPI for collision avoidance at the limits of handling (see README.md)."""


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("mmppi")
    except Exception:  # noqa: BLE001 - a source tree without installed metadata
        return "0+unknown"


__version__ = _version()
