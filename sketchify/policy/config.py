"""Policy architecture config and presets (frozen dataclasses, validated once here).

A ``PolicyConfig`` is everything needed to rebuild the network: it is stored as JSON in every
checkpoint's metadata. ``action_dim`` comes from the data, so presets leave it at 0 and
``resolve_config`` fills it in.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any

from sketchify.policy.errors import PolicyError

GOAL_MODALITIES = ("sketch", "image", "language")
# Language goals' instruction encoders (policy/instruction.py): "transformer" keeps word order,
# "bag" (a mean of word vectors) is the encoder of checkpoints saved before this choice existed.
INSTRUCTION_ENCODERS = ("transformer", "bag")
INSTRUCTION_HEADS = 4  # the transformer encoder's attention heads
_CAMERA = re.compile(r"^[A-Za-z0-9_-]+$")  # a shard's camera names (``obs.<camera>.NNNN.jpg``)

# EfficientNet variant -> (width multiplier, depth multiplier, native resolution) (Tan & Le 2019).
EFFICIENTNET_VARIANTS: dict[str, tuple[float, float, int]] = {
    "b0": (1.0, 1.0, 224),
    "b1": (1.0, 1.1, 240),
    "b2": (1.1, 1.2, 260),
    "b3": (1.2, 1.4, 300),
}


def _fail(key: str, value: Any, why: str) -> None:
    raise PolicyError(f"policy config {key} = {value!r}: {why}")


@dataclass(frozen=True)
class PolicyConfig:
    goal: str = "sketch"  # "sketch" (RT-Sketch) | "image" (RT-Goal-Image) | "language" (RT-1)
    image_size: int = 300  # frames and goal are resized (after the crop) to this square size
    crop_scale: float = 0.95  # side of RT-1's crop: random at training, centred at inference
    # The square of the camera image the policy looks at, (x0, y0, side) relative to the image;
    # RT-1's crop is taken within it. A fixed camera's workspace, so pixels go to the objects.
    view: tuple[float, float, float] = (0.0, 0.0, 1.0)
    # The square of the camera image that the goal images show (relabel's [goal] view, recorded
    # in the shards): the goal's crop is cut from it, not from a whole frame. Must hold ``view``.
    goal_view: tuple[float, float, float] = (0.0, 0.0, 1.0)
    width_mult: float = 1.2  # EfficientNet width multiplier (B3)
    depth_mult: float = 1.4  # EfficientNet depth multiplier (B3)
    # EfficientNet's total stride (RT-1: 32). 16 or 8 keep the later stages at a higher
    # resolution, so a small image still gives TokenLearner a map to pick places from.
    output_stride: int = 32
    history: int = 6  # D, frames per window
    tokens_per_frame: int = 8  # TokenLearner output tokens per frame
    d_model: int = 512
    layers: int = 8
    heads: int = 8
    ff_dim: int = 2048
    dropout: float = 0.1
    action_dim: int = 0  # A; 0 until the data fills it in
    action_bins: int = 256
    # Action chunking (ACT, Zhao et al. 2023): each step predicts its own and the next chunk - 1
    # actions; inference ensembles the overlapping predictions (``Policy``). 1 is RT-1.
    chunk: int = 1
    # CoordConv (Liu et al. 2018): two channels of pixel x, y in [-1, 1] beside the image, so the
    # convolutions can tell where in the fixed camera's view a thing is, not only what it is.
    coord_channels: bool = False
    keypoints: int = 0  # spatial-softmax keypoints of the stride-``keypoint_stride`` features, one token (0: none)
    # The scale of the map the keypoints are expectations over: 8 (10 x 10 at 80 px), or 4 (20 x 20:
    # a cell ~1 cm of the recipe's counter, the precision a placement needs, at little extra cost).
    keypoint_stride: int = 8
    # Proprioception (LeRobot's observation.state; RT-1 has none): the robot's state vector,
    # standardised with the training data's mean and std, is one more token per frame. The
    # statistics come from the data (like action_dim); empty: no state input.
    state_mean: tuple[float, ...] = ()
    state_std: tuple[float, ...] = ()
    instruction_buckets: int = 4096  # hashed word vocabulary (language goals)
    instruction_dim: int = 512  # FiLM conditioning width (language goals)
    instruction_words: int = 32  # words kept per instruction
    # "transformer" (word order and binding) | "bag" (mean of word vectors, order-blind). A
    # config stored without this key is a bag-of-words policy (from_dict).
    instruction_encoder: str = "transformer"
    # The cameras whose frames the policy sees (shard ``views``), the goal camera first: each
    # camera's frame is tokenised as one camera's is (fused with the goal, its own keypoints),
    # plus a learned embedding of which camera it is. Empty: one camera, the goal camera's frames
    # (``obs``), which is what every checkpoint written before several cameras means.
    cameras: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.goal not in GOAL_MODALITIES:
            _fail("goal", self.goal, f"must be one of {', '.join(GOAL_MODALITIES)}")
        if self.image_size < 32:
            _fail("image_size", self.image_size, "must be at least 32 (EfficientNet strides by 32)")
        if not 0.5 <= self.crop_scale <= 1.0:
            _fail("crop_scale", self.crop_scale, "must be in [0.5, 1]")
        for key in ("width_mult", "depth_mult"):
            if getattr(self, key) <= 0:
                _fail(key, getattr(self, key), "must be positive")
        for key in ("history", "tokens_per_frame", "d_model", "layers", "heads", "ff_dim", "action_bins",
                    "chunk"):
            if getattr(self, key) < 1:
                _fail(key, getattr(self, key), "must be at least 1")
        if self.instruction_encoder not in INSTRUCTION_ENCODERS:
            _fail("instruction_encoder", self.instruction_encoder, f"must be one of {', '.join(INSTRUCTION_ENCODERS)}")
        transformer = self.goal == "language" and self.instruction_encoder == "transformer"
        if transformer and self.instruction_dim % INSTRUCTION_HEADS:
            _fail("instruction_dim", self.instruction_dim,
                  f"must be divisible by the transformer encoder's {INSTRUCTION_HEADS} heads")
        if self.output_stride not in (8, 16, 32):
            _fail("output_stride", self.output_stride, "must be 8, 16 or 32")
        if self.d_model % self.heads:
            _fail("d_model", self.d_model, f"must be divisible by heads = {self.heads}")
        if self.keypoints < 0:
            _fail("keypoints", self.keypoints, "must be >= 0")
        if self.keypoint_stride not in (4, 8, 16):
            _fail("keypoint_stride", self.keypoint_stride, "must be 4, 8 or 16")
        if self.action_dim < 0:
            _fail("action_dim", self.action_dim, "must be >= 0")
        if not 0.0 <= self.dropout < 1.0:
            _fail("dropout", self.dropout, "must be in [0, 1)")
        # JSON gives lists: store tuples, so a loaded config equals the one saved.
        object.__setattr__(self, "view", tuple(float(v) for v in self.view))
        x0, y0, side = self.view if len(self.view) == 3 else (-1.0, -1.0, 0.0)
        if min(x0, y0) < 0.0 or side <= 0.0 or max(x0, y0) + side > 1.0 + 1e-9:
            _fail("view", self.view, "must be (x0, y0, side) with the square inside the image [0, 1]")
        object.__setattr__(self, "goal_view", tuple(float(v) for v in self.goal_view))
        gx, gy, gside = self.goal_view if len(self.goal_view) == 3 else (-1.0, -1.0, 0.0)
        if min(gx, gy) < 0.0 or gside <= 0.0 or max(gx, gy) + gside > 1.0 + 1e-9:
            _fail("goal_view", self.goal_view, "must be (x0, y0, side) with the square inside the image [0, 1]")
        if x0 < gx - 1e-6 or y0 < gy - 1e-6 or x0 + side > gx + gside + 1e-6 or y0 + side > gy + gside + 1e-6:
            _fail("view", self.view, f"must lie inside the goal's view {self.goal_view} (the goal shows no more)")
        object.__setattr__(self, "state_mean", tuple(float(v) for v in self.state_mean))
        object.__setattr__(self, "state_std", tuple(float(v) for v in self.state_std))
        if len(self.state_mean) != len(self.state_std):
            _fail("state_std", self.state_std, f"needs one value per state_mean entry ({len(self.state_mean)})")
        if any(not v > 0 for v in self.state_std):
            _fail("state_std", self.state_std, "every value must be positive")
        object.__setattr__(self, "cameras", tuple(str(c) for c in self.cameras))
        if len(self.cameras) == 1:
            _fail("cameras", self.cameras, "one camera is () (the goal camera's frames), several are listed")
        if len(set(self.cameras)) != len(self.cameras) or not all(_CAMERA.match(c) for c in self.cameras):
            _fail("cameras", self.cameras, "must be distinct camera names (letters, digits, '_' and '-')")

    @property
    def state_dim(self) -> int:
        """Length of the state vector the policy takes (0: none)."""
        return len(self.state_mean)

    @property
    def num_cameras(self) -> int:
        return len(self.cameras) or 1

    @property
    def camera_tokens(self) -> int:
        """Tokens of one camera's frame: TokenLearner's, + 1 for the keypoints."""
        return self.tokens_per_frame + (1 if self.keypoints else 0)

    @property
    def frame_tokens(self) -> int:
        """Tokens per history step: each camera's, + 1 for the state."""
        return self.num_cameras * self.camera_tokens + (1 if self.state_dim else 0)

    @property
    def stem_channels(self) -> int:
        """6 with early fusion (goal + frame), 3 for language goals (the frame only); + 2
        with coordinate channels."""
        return (3 if self.goal == "language" else 6) + (2 if self.coord_channels else 0)

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        if not self.cameras:  # one camera: the JSON (and so the checkpoint's bytes) as before
            del data["cameras"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            _fail(unknown[0], data[unknown[0]], "unknown key")
        # Configs saved before instruction_encoder existed had the bag-of-words encoder.
        return cls(**{"instruction_encoder": "bag", **data})


def efficientnet(variant: str) -> dict[str, float]:
    """``{"width_mult", "depth_mult"}`` of an EfficientNet variant ("b0" ... "b3")."""
    if variant not in EFFICIENTNET_VARIANTS:
        _fail("efficientnet", variant, f"must be one of {', '.join(EFFICIENTNET_VARIANTS)}")
    width, depth, _ = EFFICIENTNET_VARIANTS[variant]
    return {"width_mult": width, "depth_mult": depth}


# CI: trains in minutes on 2 CPU cores.
_TINY = PolicyConfig(
    image_size=64, width_mult=0.25, depth_mult=0.5, d_model=64, layers=2, heads=4,
    ff_dim=128, dropout=0.0, instruction_dim=64, instruction_buckets=1024,
)

PRESETS: dict[str, PolicyConfig] = {
    "tiny": _TINY,
    # The closed-loop sim recipe on 2 CPU cores (examples/recipe_move_near.sh): tiny's network
    # with a 2-frame history, 4-step action chunks, coordinate channels, and the view of the sim's
    # fixed head camera that holds the counter's workspace (objects, hand, carry height: it
    # projects inside x, y in [0.2, 0.95] of the image), so 64 px see it 1.3x larger.
    "sim": dataclasses.replace(_TINY, history=2, chunk=4, coord_channels=True, view=(0.2, 0.2, 0.75)),
    # A quick real run on one GPU (or a patient CPU).
    "small": PolicyConfig(
        image_size=128, width_mult=0.5, depth_mult=1.0, d_model=256, layers=4, heads=4,
        ff_dim=1024, instruction_dim=256, instruction_buckets=2048,
    ),
    # RT-1's size: 300x300, EfficientNet-B3, 8 layers, d_model 512 (about 35M parameters).
    # ff_dim 1792 (3.5 x d_model) puts the sketch network at ~35M, language goals at ~39M.
    "rt1": PolicyConfig(**efficientnet("b3"), ff_dim=1792, instruction_buckets=2048),
}


def resolve_config(preset: str, **overrides: Any) -> PolicyConfig:
    """The preset ``preset`` with ``overrides`` (e.g. goal, action_dim) applied and validated."""
    if preset not in PRESETS:
        raise PolicyError(f"unknown preset {preset!r}: choose one of {', '.join(PRESETS)}")
    return dataclasses.replace(PRESETS[preset], **overrides)
