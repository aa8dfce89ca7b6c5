"""Co-simulation master, scenarios, metrics, wave-code analysis, plots and the ``waterflood`` CLI."""
