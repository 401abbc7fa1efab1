"""Tools beside the command line: ``bench`` (the ``ans-debit bench`` figures, as JSON)."""
