"""The one version number of waterflood-cosim (read by pyproject.toml, the CLI and the FMUs)."""

__version__ = "0.2.0"
