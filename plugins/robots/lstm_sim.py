"""The LSTM simulator: a robot whose dynamics are a fitted forward model (thesis §6.3).

``lstm-sim`` loads an ``fm-lstm`` artifact (``--robot-set model=DIR``) and, optionally,
an ``fm-ann`` (``simple=DIR``) that fills the LSTM's actuation history for its first T
steps, as Alg. 3 does. Its spec is the spec of the robot the data came from, so every
controller runs on it unchanged (in silico, Fig. 6.14); learned from a real arm, its spec
says ``hardware = false`` (it is a simulation) and ``extra["hardware_arm"]`` names the arm.
It is batched: each step is one forward pass of the network over the window of the last
T + 1 positions and actuations of every batch element::

    x_{t+1} = FM([x_t .. x_{t-T}], [tau_t .. tau_{t-T}])

After ``reset`` the history holds the rest position and zero actuations, which is the
robot's true past when it starts at rest; ``reset_history`` starts it anywhere else
(e.g. on a trajectory's first points, Alg. 3), where the simple FM bridges the steps
whose actuation history is unknown.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from harness import Robot, RobotSpec, Scenario, UserError
from harness_plugins.robots.settings import LSTMSimSettings


class _WindowLSTM:
    """The fm-lstm's forward pass specialised for sliding windows, same numbers as the model.

    Scaling is affine, so it is folded into the input and output layers; the input
    projection of each window element is computed once, when it enters the window, and
    kept while it slides through, so a step costs one input projection plus T hidden
    recurrences (the first of T + 1 starts from a zero state and needs none).
    """

    def __init__(self, fm: Any) -> None:
        lstm, head = fm.net.lstm, fm.net.head
        xs, ys = fm.x_scaler, fm.y_scaler
        H = lstm.hidden_size
        # torch orders the gates (i, f, g, o); (i, f, o, g) lets one sigmoid cover three
        order = torch.cat([torch.arange(0, 2 * H), torch.arange(3 * H, 4 * H), torch.arange(2 * H, 3 * H)])
        w_ih = lstm.weight_ih_l0.detach()[order] / xs.scale[None, :]
        self.w_ih_t = w_ih.T.contiguous()
        bias = (lstm.bias_ih_l0 + lstm.bias_hh_l0).detach()[order]
        self.b = bias - (w_ih * xs.shift[None, :]).sum(1)
        self.w_hh_t = lstm.weight_hh_l0.detach()[order].T.contiguous()
        self._buf: tuple[Tensor, ...] | None = None
        self.head_w_t = (head.weight.detach() * ys.scale[:, None]).T.contiguous()
        self.head_b = head.bias.detach() * ys.scale + ys.shift
        self.H = H

    def project(self, x: Tensor) -> Tensor:
        """Input projections of raw features ``(..., P + k)``."""
        return torch.addmm(self.b, x.reshape(-1, x.shape[-1]), self.w_ih_t).reshape(*x.shape[:-1], -1)

    def run(self, proj: Tensor, oldest: int = 0) -> Tensor:
        """Output (the predicted step) from window projections ``(B, T+1, 4H)``, a ring
        whose oldest element is at index ``oldest``.

        Gates are reordered to (i, f, o, g) so one sigmoid covers three of them, and the
        work happens in place in buffers reused across steps (allocation dominates here).
        """
        H, B = self.H, proj.shape[0]
        if self._buf is None or self._buf[0].shape[0] != B:
            self._buf = (torch.empty(B, 4 * H), torch.empty(B, H), torch.empty(B, H), torch.empty(B, H))
        gates, c, h, tmp = self._buf
        n = proj.shape[1]
        for j in range(n):
            x = proj[:, (oldest + j) % n]
            if j == 0:
                gates.copy_(x)
            else:
                torch.addmm(x, h, self.w_hh_t, out=gates)
            gates[:, : 3 * H].sigmoid_()
            gates[:, 3 * H :].tanh_()
            i, f, o, g = gates[:, :H], gates[:, H : 2 * H], gates[:, 2 * H : 3 * H], gates[:, 3 * H :]
            if j == 0:
                torch.mul(i, g, out=c)
            else:
                c.mul_(f).addcmul_(i, g)
            torch.tanh(c, out=tmp)
            torch.mul(o, tmp, out=h)
        return torch.addmm(self.head_b, h, self.head_w_t)


class LSTMSimulator(Robot):
    """A learned simulator built from an ``fm-lstm`` artifact (and an optional ``fm-ann``).

    Settings: :class:`~harness_plugins.robots.settings.LSTMSimSettings` (``--robot-set``).
    ``LSTMSimulator(model_dir, simple_dir)`` is accepted too: a string in place of the
    settings is the ``model`` folder.
    """

    def __init__(
        self, settings: LSTMSimSettings | str | None = None, simple: str | None = None, **overrides: Any
    ) -> None:
        from harness_plugins.models.nets import FMANN, FMLSTM

        if isinstance(settings, str):
            overrides, settings = {"model": settings, **overrides}, None
        if simple is not None:
            overrides["simple"] = simple
        self.settings = LSTMSimSettings.build(settings, overrides)
        model, simple_dir = self.settings.model, self.settings.simple
        if not model:
            raise UserError("lstm-sim needs a fitted fm-lstm artifact: --robot-set model=DIR")
        self.fm = FMLSTM.load(model)
        base = self.fm.spec
        assert base is not None
        self.simple = FMANN.load(simple_dir, base) if simple_dir else None
        # Same spec as its source robot (controllers and artifacts are keyed by it); scenarios
        # the simulator can play are those that only touch the read-out. Learned from a real
        # arm, it is still a simulation (batched, nothing to vent): not hardware, and its
        # ``extra["hardware_arm"]`` names the arm it imitates.
        spec = {**base.to_dict(), "scenarios": [s for s in ("nominal", "sensor-noise", "frame-shift")]}
        if base.hardware:
            spec |= {"hardware": False, "extra": {**base.extra, "hardware_arm": base.name}}
        self.spec = RobotSpec.from_dict(spec)
        self.noise_mm = self.settings.noise_mm
        self.T = self.fm.horizon
        self.P = 3 * self.spec.n_points
        self.rest = torch.tensor(self.fm.meta["rest_positions"], dtype=torch.float32)
        if self.rest.numel() != self.P:
            raise UserError(f"{model}: the model predicts {self.rest.numel()} coordinates, the spec tracks {self.P}")
        self._gen = torch.Generator()
        self._fast = _WindowLSTM(self.fm)
        self.scale: Tensor | None = None
        """Per batch element and coordinate ``(B, P)``: the read-out is scaled about the rest
        position by it (None: no scaling), a disturbed arm that moves ``scale`` times as far
        from rest as the model's. The model's own state (its history) stays unscaled, so the
        disturbance does not compound step after step; ``prediction`` holds that unscaled
        position, what the undisturbed arm would reach."""
        self.prediction: Tensor | None = None

    def _reset(self, seed: int, scenario: Scenario, batch_size: int) -> Tensor:
        self._gen.manual_seed(seed)
        self._noise = scenario.get("mm") if scenario.family == "sensor-noise" else self.noise_mm
        shift = scenario.get("mm") / 1000.0 if scenario.family == "frame-shift" else 0.0
        self._shift = torch.tensor([shift, 0.0, 0.0], dtype=torch.float32)
        return self.reset_history(self.rest.expand(batch_size, self.P), bridge=False)

    def reset_history(self, positions: Tensor, bridge: bool = True, mask: Tensor | None = None) -> Tensor:
        """Start from a given past: ``positions`` is ``(B, P)`` (held still) or ``(B, T+1, P)``
        (newest first), with zero actuations. With ``bridge`` the simple FM predicts the
        first T steps, whose actuation history is unknown (Alg. 3). With ``mask`` ``(B,)``
        only those batch elements restart (the others keep their state)."""
        n = self.T + 1
        hist = positions.to(torch.float32)
        if hist.dim() == 2:
            hist = hist[:, None, :].expand(-1, n, -1)
        zeros = torch.zeros(hist.shape[0], n, self.spec.n_actuators)
        steps = self.T if (bridge and self.simple is not None) else 0
        window = self._fast.project(torch.cat([hist, zeros], dim=2).flip(1))  # oldest first
        if mask is None:
            self.batch_size = hist.shape[0]
            self.hx, self.hu = hist.clone().contiguous(), zeros
            self._bridge = torch.full((self.batch_size,), steps, dtype=torch.int64)
            self.proj = window.contiguous()
            self._oldest = 0  # ring index of the oldest window element in self.proj
        else:
            idx = mask.nonzero().squeeze(1)
            self.hx[idx], self.hu[idx] = hist[idx], zeros[idx]
            self._bridge[idx] = steps
            # ring slot r holds window element (r - oldest) mod n
            order = (torch.arange(n) - self._oldest) % n
            self.proj[idx] = window[idx][:, order]
        return self._observe()

    def _observe(self) -> Tensor:
        x = self.hx[:, 0]
        if self.scale is not None:
            x = self.rest + self.scale * (x - self.rest)
        x = x.reshape(self.batch_size, self.spec.n_points, 3) + self._shift
        if self._noise > 0:
            x = x + torch.randn(x.shape, generator=self._gen) * (self._noise / 1000.0)
        return x

    def advance(self, actuation: Tensor) -> Tensor:
        """One step without the public ``step``'s per-call checks, for a caller that has
        bounded the actuation already (the training hot loop); the same numbers as ``step``."""
        return self._step(actuation)

    def _step(self, actuation: Tensor) -> Tensor:
        a = actuation.to(torch.float32)
        self.hu = torch.cat([a[:, None, :], self.hu[:, :-1]], dim=1)
        # the newest element replaces the oldest in the ring of projections
        self.proj[:, self._oldest] = self._fast.project(torch.cat([self.hx[:, 0], a], dim=1))
        self._oldest = (self._oldest + 1) % (self.T + 1)
        nxt = self.hx[:, 0] + self._fast.run(self.proj, self._oldest)  # the model learns the step
        if self.simple is not None and bool((self._bridge > 0).any()):
            Ts = self.simple.horizon
            bridged = self.simple.predict((self.hx[:, : Ts + 1], self.hu[:, : Ts + 1]))
            nxt = torch.where((self._bridge > 0)[:, None], bridged, nxt)
            self._bridge = (self._bridge - 1).clamp_min(0)
        if not bool(torch.isfinite(nxt).all()):
            raise RuntimeError("the forward model produced NaN or inf")
        self.prediction = nxt
        self.hx = torch.cat([nxt[:, None, :], self.hx[:, :-1]], dim=1)
        return self._observe()

    def describe(self) -> dict[str, Any]:
        """What the simulator was built from."""
        return {
            "source_robot": self.spec.name,
            "source_is_hardware": "hardware_arm" in self.spec.extra,
            "horizon": self.T,
            "fm_test_tip_mean_mm": self.fm.meta.get("test", {}).get("tip_mean_mm", float("nan")),
            "bridge_model": "fm-ann" if self.simple is not None else "none",
        }
