"""The ``lsgis`` command line: one module per command, shared options in :mod:`lsgis.cli.options`."""
