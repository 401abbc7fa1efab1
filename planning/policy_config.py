"""Settings of the learned global policy (``planning.learned``), importable without torch."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PolicyNetConfig:
    """The network and the observation it was trained on (the deployed policy builds the same one)."""

    channels: int = 8
    cells: int = 64
    """Side G of the observation windows."""
    widths: tuple[int, ...] = (32, 64, 64, 32)
    features: int = 256
    hidden: int = 64
    """The actor's (and critic's) hidden layer."""
    local_res_m: float = 0.10
    global_res_m: float = 0.40
    goal_range_m: float = 12.8
    steps_per_goal: int = 25
    feature_norm: bool = False
    """A layer norm after each of the encoder's two linear layers (before their ReLU). Without it the features
    grow with the filled part of the map and with training until the actor's tanh layer saturates and its
    mean action stops depending on the map (``ans_debit.training.policy.PolicyTrainConfig.feature_norm``).
    False for checkpoints written before it existed."""

    def check(self) -> PolicyNetConfig:
        if self.cells % 8:
            raise ValueError(f"cells {self.cells} is not a multiple of 8 (three 2 x 2 pools)")
        if len(self.widths) != 4:
            raise ValueError(f"widths {self.widths} must name four convolutions")
        return self


@dataclass(frozen=True)
class LearnedPolicyConfig:
    """The navigator's learned global policy (``--policy learned``)."""

    checkpoint: str | None = None
    """A global-policy checkpoint (None: the shipped planning/weights/global-policy.safetensors)."""
    blacklist_radius_cells: int = 12
    """A network goal this close to a goal dropped in this episode gives way to the frontier policy's."""
    threads: int = 0
    """torch threads for the network (0: leave torch's setting)."""
    sample: bool = False
    """Draw the goal from the policy's Gaussian (the episode's seeded generator) instead of taking its mean."""
    checkpoint_sha256: str | None = None
    """Recorded by the runner: the checkpoint's SHA-256 (and its JSON's)."""
