"""The floor every wing stands on: errors and stopping (``errors``), config helpers (``configtools``), worker
pools that cannot hang (``workers``) and run directories written atomically (``rundir``). Imports nothing
else of the project."""
