"""Planning: the FMM local planner, collision map and global policies (arrive with the navigator issue).
May use ``mapping``'s map types; never imports ``ans_debit`` or ``viz``."""
