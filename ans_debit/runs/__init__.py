"""Running and judging the navigator: ``config`` (a run's config), ``runner`` (episodes into a run directory,
resumable, on workers or Ray), ``batching`` (lockstep episodes), ``evaluation`` and ``metrics`` (the paper's
metrics and the map's), ``sweep`` and ``forking`` (threshold sweeps that share their prefix),
``episode_sets`` and ``generalization`` (the out-of-distribution report)."""
