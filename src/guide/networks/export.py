"""ONNX-exportable deterministic actor with explicit recurrent state.

``ActorExport(model).forward`` takes, in order (``B`` = batch, usually 1 on the robot;
observations in ``guide.contracts.ACTOR_KEYS`` order):

==============  =================  ==========================================================
input           shape              meaning
==============  =================  ==========================================================
prop_low        (B, 10, 46)        10 Hz proprio history (``guide.contracts.PROPRIO_SLICES``)
prop_high       (B, 20, 46)        200 Hz proprio, ``prop_high[:, -1] == prop_low[:, -1]``
depth           (B, 8, 30, 43)     depth history in [-0.5, 0.5]; only ``depth[:, -1]`` is read
goal0           (B, 3)             initial target [x m, y m, yaw rad] in the spawn body frame
h_prop          (B, Hp)            proprio GRU state
h_spatial       (B, Hs)            spatial GRU state
depth_feat      (B, 8, Dd)         features of the last 8 depth frames
fresh           (B,)               1.0 on the first step of an episode, else 0.0
pose            (B, 3) or (B, 4)   ``odometry_prior`` only: dead-reckoned pose in the spawn frame
                                   (and, ``odometry_gyro_bias``, the gyro's bias estimate)
goal_b, spawn_b (B, 3) each        ``gt-train`` only: ground-truth target / spawn (body frame)
==============  =================  ==========================================================

and returns ``action_mean (B, 3)`` [vx m/s, vy m/s, wz rad/s], then the enabled anchors
(``vel``, ``goal``, ``spawn``; (B, 3) each), then the new state ``h_prop_out``,
``h_spatial_out``, ``depth_feat_out``, ``fresh_out`` (and ``pose_out``). The exact names are in
``input_names`` / ``output_names``; ``state_shapes(batch)`` gives the zero-state shapes (the
initial state is zeros with ``fresh = 1``). ``gt-inference`` exports its learned predictors
(no ground truth on a robot).
"""

from __future__ import annotations

import torch
from torch import nn

from guide.contracts import ACTOR_KEYS, ORACLE_KEYS
from guide.networks.guide_net import GuideActorCritic


class ActorExport(nn.Module):
    """Deterministic actor step of a :class:`GuideActorCritic` (shares its parameters)."""

    def __init__(self, model: GuideActorCritic) -> None:
        super().__init__()
        self.model = model
        self.gt_train = model.spec.gt_train
        self.state_keys = tuple(model.state_keys)
        extra = ORACLE_KEYS if self.gt_train else ()
        self.input_names: list[str] = [*ACTOR_KEYS, *self.state_keys, *extra]
        self.anchor_names: list[str] = list(model.anchor_names)
        self.output_names: list[str] = [
            "action_mean",
            *self.anchor_names,
            *(f"{k}_out" for k in self.state_keys),
        ]

    def state_shapes(self, batch: int = 1) -> dict[str, tuple[int, ...]]:
        """Shapes of the recurrent state inputs for ``batch`` envs."""
        return {k: tuple(v.shape) for k, v in self.model.initial_state(batch, "cpu").items()}

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Inputs in :attr:`input_names` order (see the module docstring); outputs in
        :attr:`output_names` order."""
        prop_low, prop_high, depth, goal0 = inputs[:4]
        n = len(self.state_keys)
        state = dict(zip(self.state_keys, inputs[4 : 4 + n]))
        goal_b, spawn_b = (inputs[4 + n], inputs[5 + n]) if self.gt_train else (None, None)
        mean, anchors, new = self.model._step(
            prop_low, prop_high, depth[:, -1], goal0, state, goal_b, spawn_b, False
        )
        return (mean, *(anchors[k] for k in self.anchor_names),
                *(new[k] for k in self.state_keys))  # fmt: skip

    def example_inputs(self, batch: int = 1) -> tuple[torch.Tensor, ...]:
        """Zero inputs of the right shapes (initial state), e.g. for ``torch.onnx.export``."""
        m = self.model
        p = next(m.parameters())
        dev = p.device
        dh, dw = m.depth_hw
        inputs = [
            torch.zeros(batch, m.n_low, m.frame_dim, device=dev),
            torch.zeros(batch, m.n_high, m.frame_dim, device=dev),
            torch.zeros(batch, m.n_frames, dh, dw, device=dev),
            torch.zeros(batch, 3, device=dev),
            *m.initial_state(batch, dev).values(),
        ]
        if self.gt_train:
            inputs += [torch.zeros(batch, 3, device=dev), torch.zeros(batch, 3, device=dev)]
        return tuple(inputs)


def export_onnx(model: GuideActorCritic, path: str, batch: int = 1, opset: int = 17) -> ActorExport:
    """Export ``model``'s deterministic actor to ONNX at ``path`` (dynamic batch axis).

    Returns the :class:`ActorExport` wrapper (its ``input_names`` / ``output_names`` are the
    ONNX graph's names).
    """
    wrapper = ActorExport(model).eval()
    args = wrapper.example_inputs(batch)
    dyn = {n: {0: "batch"} for n in wrapper.input_names + wrapper.output_names}
    with torch.no_grad():
        torch.onnx.export(
            wrapper,
            args,
            path,
            input_names=wrapper.input_names,
            output_names=wrapper.output_names,
            dynamic_axes=dyn,
            opset_version=opset,
            dynamo=False,
        )
    return wrapper
