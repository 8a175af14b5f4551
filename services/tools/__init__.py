"""The tools: the ``twr`` command line, the launcher (``twr up``), the demo, plots and the
health check."""
