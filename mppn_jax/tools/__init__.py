"""Tools around a finished run: ``pick`` members into policy files, load and replay them,
``render`` videos, the plots and ``report.html`` (docs/policies.md, docs/report.md)."""
