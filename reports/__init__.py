"""reports: PDF reports of an analysis and the ``mpcverify`` command line."""
