"""Mapping: frame conventions (``mapping.frames``) and, from the navigator issue on, egocentric
projection and global-map registration. Never imports ``ans_debit`` or ``viz``."""
