"""ans-debit: modular image-goal navigation (Active Neural SLAM + the DEBiT goal detector) on an embedded
simulator. Importing the package registers the gymnasium environments ``ans_debit/ImageNav-v0`` and
``ans_debit/InstanceImageNav-v0`` and the global policy's map-level ``ans_debit/MapExplore-v0`` (a dictionary
entry each; nothing is loaded)."""

__version__ = "0.1.0"


def _register() -> None:
    import gymnasium as gym

    for env_id, entry in (
        ("ans_debit/ImageNav-v0", "ans_debit.sim.envs:ImageNavEnv"),
        ("ans_debit/InstanceImageNav-v0", "ans_debit.sim.envs:InstanceImageNavEnv"),
    ):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, max_episode_steps=1000)
    if "ans_debit/MapExplore-v0" not in gym.registry:  # its own episode length (ExploreEnvConfig.max_steps)
        gym.register(id="ans_debit/MapExplore-v0", entry_point="ans_debit.sim.explore_env:MapExploreEnv")


_register()
