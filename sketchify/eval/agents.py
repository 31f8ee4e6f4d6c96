"""What acts in an episode: a checkpoint, or a baseline (expert, noop, random).

An agent has ``needs_observation`` (whether ``act`` reads camera frames), ``reset(goal,
scenario, world)`` at the start of an episode and ``act(observation) -> float32 (11,)`` per
control step, in RT-1's action layout (``sim.skills.ACTION_NAMES``; mode 1.0 = terminate).
``AGENTS`` maps a baseline kind to its factory ``(rng) -> agent``; it is the registry the CLI's
``--policy`` looks names up in.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from sketchify.eval.config import ENSEMBLE_DECAY
from sketchify.eval.errors import EvalError

ACTION_DIM = 11
MODE = 10  # index of the mode dimension
GRIPPER = 6


class Agent(Protocol):
    needs_observation: bool

    def reset(self, goal: np.ndarray | str, scenario: Any, world: Any) -> None: ...

    def act(self, observation: np.ndarray | None) -> np.ndarray: ...


class ExpertAgent:
    """The scripted expert from the episode's start state: the upper bound (privileged state)."""

    needs_observation = False

    def __init__(self, rng: np.random.Generator) -> None:
        self._expert: Any = None

    def reset(self, goal: np.ndarray | str, scenario: Any, world: Any) -> None:
        from sketchify.sim.skills import make_expert

        self._expert = make_expert(scenario.scene, world)

    def act(self, observation: np.ndarray | None) -> np.ndarray:
        return self._expert.act()


class NoopAgent:
    """Zero action every step (gripper open), never terminates: the arm holds its pose."""

    needs_observation = False

    def __init__(self, rng: np.random.Generator) -> None:
        pass

    def reset(self, goal: np.ndarray | str, scenario: Any, world: Any) -> None:
        pass

    def act(self, observation: np.ndarray | None) -> np.ndarray:
        return np.zeros(ACTION_DIM, np.float32)


class RandomAgent:
    """Uniform within the action limits (position and rotation deltas, gripper open / close),
    never terminates (a random stop would end most episodes in a few steps). Seeded per episode."""

    needs_observation = False

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def reset(self, goal: np.ndarray | str, scenario: Any, world: Any) -> None:
        pass

    def act(self, observation: np.ndarray | None) -> np.ndarray:
        from sketchify.sim.world import MAX_DPOS, MAX_DROT

        a = np.zeros(ACTION_DIM, np.float32)
        a[:3] = self.rng.uniform(-MAX_DPOS, MAX_DPOS, 3)
        a[3:6] = self.rng.uniform(-MAX_DROT, MAX_DROT, 3)
        a[GRIPPER] = 1.0 if self.rng.random() < 0.5 else -1.0
        return a


class CheckpointAgent:
    """A trained policy (``sketchify.policy.inference.Policy``): camera frame in, action out."""

    needs_observation = True

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.world: Any = None

    def reset(self, goal: np.ndarray | str, scenario: Any, world: Any) -> None:
        self.policy.reset(goal)
        self.world = world

    def act(self, observation: np.ndarray | None) -> np.ndarray:
        if not self.policy.cfg.state_dim:
            return self.policy.act(observation)
        # The state as ``sim record`` writes it (/joint_states positions, JOINT_NAMES order).
        return self.policy.act(observation, np.asarray(self.world.joint_state()[0], np.float32))


AGENTS: dict[str, Callable[[np.random.Generator], Agent]] = {
    "expert": ExpertAgent,
    "noop": NoopAgent,
    "random": RandomAgent,
}


def load_checkpoint_policy(path: str, threads: int, readout: str = "mode", ensemble_decay: float = ENSEMBLE_DECAY) -> Any:
    """``Policy.load`` with the action layout checked (the simulator speaks RT-1's 11 dims)."""
    import torch

    from sketchify.policy.inference import Policy

    torch.set_num_threads(threads)
    policy = Policy.load(path, readout=readout, ensemble_decay=ensemble_decay)
    if policy.cfg.cameras:  # a wrong input would act on one camera's frame copied to the others
        raise EvalError(
            f"{path}: the policy sees cameras {', '.join(policy.cfg.cameras)}, and the simulator renders one "
            f"camera; evaluate it offline on shards of those cameras (eval --shards)"
        )
    if policy.action_tokenizer.dim != ACTION_DIM:
        raise EvalError(
            f"{path}: the policy predicts {policy.action_tokenizer.dim} action dims; the simulator "
            f"takes RT-1's {ACTION_DIM} (train it on sim recordings)"
        )
    return policy
