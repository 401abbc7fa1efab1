"""Perception: the DEBiT binocular encoder, RPEV and CroCo heads (arrive with the DEBiT issues).
Never imports ``ans_debit``, ``mapping``'s simulator-facing parts or ``viz``."""
