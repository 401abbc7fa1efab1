"""The navigator and its plug-ins: ``navigator`` (``ANSAgent``: mapper, pose source, exploration policy,
planner and the switch to the goal), ``components`` (the registry of every plug-in kind), ``config``
(``AgentConfig``), ``goal_switch`` (the goal decisions), ``belief`` (the evidence rule's goal belief),
``goal_object`` (Instance-ImageNav's goal object), ``oracle`` (the shortest-path agent) and
``noise_profile`` (a detector's errors replayed by the oracle). Sees the world only through
``ans_debit.sim``'s sensors (the privileged handle only for parts named ``gt`` or ``oracle``)."""
