"""One run of the augmented-Lagrangian training of eq. 13: the network, Adam, the
multipliers, the mini-batch loss and the per-epoch multiplier update (the driver is
:func:`~.fit.fit_lyapunov`)."""

from __future__ import annotations

import math

import numpy as np
import torch

from lyapunov_policy.errors import ModelFileError, TrainingError
from lyapunov_policy.learning.lyapunov.conditions import Guide
from lyapunov_policy.learning.lyapunov.network import LyapunovNet
from lyapunov_policy.learning.lyapunov.pairs import TINY, PairData, batches, density_weights
from lyapunov_policy.learning.lyapunov.policy import TrainingState
from lyapunov_policy.learning.lyapunov.settings import LyapunovSettings
from lyapunov_policy.learning.lyapunov.weights import FloatArray


def resolve_device(device: str | torch.device) -> torch.device:
    """The torch device named ``device`` ("cpu", "cuda", "cuda:1"); an unknown or unavailable
    device raises :class:`TrainingError`."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise TrainingError(f"unknown device {device!r} (use 'cpu' or 'cuda'): {exc}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise TrainingError(
            f"device {device!r} requested but CUDA is not available to this torch "
            f"({torch.__version__}); train with device='cpu'"
        )
    if dev.type not in ("cpu", "cuda"):
        raise TrainingError(f"unsupported device {device!r} (use 'cpu' or 'cuda')")
    return dev


class Trainer:
    """One run of the augmented-Lagrangian training: network, Adam, multipliers and data."""

    def __init__(
        self,
        net: LyapunovNet,
        data: PairData,
        s: LyapunovSettings,
        dev: torch.device,
        dtype: torch.dtype,
        batch_size: int,
        u_workspace: FloatArray | None = None,
        guide: Guide | None = None,
    ) -> None:
        self.net, self.data, self.s, self.dev, self.dtype = net, data, s, dev, dtype
        self.guide = guide
        self.guide_bad = 0.0  # fraction of the last epoch's guide points with cos(−∇V, g) <= 0
        d = data.u.shape[1]
        cap = max(8 * s.guide.hard, 1)
        self.hard_u = np.zeros((cap, d))  # ring buffer of guide points that violated the hinge
        self.hard_t = np.zeros((cap, d))
        self.hard_n = 0  # points stored so far (all time)
        self.batch_size = batch_size
        self.optimizer = torch.optim.Adam(net.parameters(), lr=s.optimiser.lr)
        n_pairs = data.pair_row.size
        self.lam_pos = torch.zeros(n_pairs, dtype=dtype, device=dev)  # λ of g⁺
        self.lam_dec = torch.zeros(n_pairs, dtype=dtype, device=dev)  # λ of g↓
        self.mu = s.constraints.mu_init
        self.last_violation = math.inf
        self.u = torch.as_tensor(data.u, dtype=dtype, device=dev)  # (M, d)
        self.pair_row = torch.as_tensor(data.pair_row, device=dev)  # (P,)
        self.vdir = torch.as_tensor(data.direction, dtype=dtype, device=dev)  # (P, d)
        self.m_dir = torch.as_tensor(data.direction_mask, device=dev)  # (P,)
        self.w_dir: torch.Tensor | None = None  # (P,) direction weights; None: all 1
        if s.optimiser.density_radius > 0:
            w = density_weights(data, s.optimiser.density_radius, s.optimiser.density_power)
            self.w_dir = torch.as_tensor(w, dtype=dtype, device=dev)
        self.m_pos = torch.as_tensor(data.positivity_mask, device=dev)
        self.m_dec = torch.as_tensor(data.decrease_mask, device=dev)
        self.radius = torch.as_tensor(data.radius, dtype=dtype, device=dev)
        c = s.constraints
        self.keep = 1.0 - c.epsilon - c.decrease_margin  # V(x_{n+1}) <= keep · V(x_n)
        uw = np.zeros((0, data.u.shape[1])) if u_workspace is None else u_workspace
        self.u_ws = torch.as_tensor(uw, dtype=dtype, device=dev)  # (N, d) workspace points
        self.r_ws = torch.linalg.vector_norm(self.u_ws, dim=-1)  # (N,)
        self.lam_ws = torch.zeros(len(uw), dtype=dtype, device=dev)  # λ of the radial condition

    # -- resuming ---------------------------------------------------------------------------------
    def restore(self, ts: TrainingState) -> None:
        """Continue from a saved training state of the same data."""
        self.net.load_arrays(ts.weights)
        self.lam_pos = torch.as_tensor(ts.lambda_positivity, dtype=self.dtype).to(self.dev)
        self.lam_dec = torch.as_tensor(ts.lambda_decrease, dtype=self.dtype).to(self.dev)
        self.mu, self.last_violation = ts.mu, ts.last_violation
        if ts.lambda_workspace.size == self.lam_ws.numel():
            self.lam_ws = torch.as_tensor(ts.lambda_workspace, dtype=self.dtype).to(self.dev)
        if not ts.adam:
            return
        params = list(self.net.parameters())
        try:
            state = {
                i: {
                    "step": torch.tensor(float(ts.adam_step)),
                    "exp_avg": torch.as_tensor(ts.adam[f"exp_avg.{i}"], dtype=self.dtype),
                    "exp_avg_sq": torch.as_tensor(ts.adam[f"exp_avg_sq.{i}"], dtype=self.dtype),
                }
                for i in range(len(params))
            }
        except KeyError as exc:
            raise ModelFileError(f"the training state lacks the Adam moment {exc}") from None
        sd = self.optimizer.state_dict()
        sd["state"] = {
            i: {k: (v.to(self.dev) if k != "step" else v) for k, v in st.items()}
            for i, st in state.items()
        }
        self.optimizer.load_state_dict(sd)

    def state(self, epoch: int, fingerprint: str, elapsed: float) -> TrainingState:
        adam: dict[str, FloatArray] = {}
        step = 0
        for i, st in self.optimizer.state_dict()["state"].items():
            adam[f"exp_avg.{i}"] = st["exp_avg"].detach().cpu().to(torch.float64).numpy()
            adam[f"exp_avg_sq.{i}"] = st["exp_avg_sq"].detach().cpu().to(torch.float64).numpy()
            step = int(float(st["step"]))
        return TrainingState(
            epoch=epoch,
            mu=float(self.mu),
            lambda_positivity=self.lam_pos.cpu().to(torch.float64).numpy(),
            lambda_decrease=self.lam_dec.cpu().to(torch.float64).numpy(),
            last_violation=float(self.last_violation),
            weights=self.net.arrays(),
            adam=adam,
            adam_step=step,
            fingerprint=fingerprint,
            elapsed=elapsed,
            lambda_workspace=self.lam_ws.cpu().to(torch.float64).numpy(),
        )

    def set_lr(self, lr: float) -> None:
        """Adam's learning rate from the next step on (the ``lr_final`` schedule)."""
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    # -- one epoch --------------------------------------------------------------------------------
    def _batch_loss(
        self, rows: torch.Tensor, local: torch.Tensor, pairs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, int]:
        """Augmented Lagrangian of one mini-batch: (loss, objective, pairs in the objective)."""
        s, mu = self.s, self.mu
        v, grad = self.net.value_and_gradient_normalised(self.u[rows])  # (n_b,), (n_b, d)
        vn, vn1, gn = v[local], v[local + 1], grad[local]
        md = self.m_dir[pairs]
        cos = (gn * self.vdir[pairs]).sum(-1) / torch.linalg.vector_norm(gn, dim=-1).clamp_min(
            1e-12
        )
        n_dir = int(md.sum())
        if self.w_dir is None:
            objective = ((1.0 + cos) * md).sum() / max(n_dir, 1)  # eq. 13, first term
        else:  # the same, each pair weighted (density_radius)
            w = self.w_dir[pairs] * md
            objective = ((1.0 + cos) * w).sum() / w.sum().clamp_min(1e-12)
        g_pos = s.constraints.positivity_margin * self.radius[pairs] - vn  # (p_b,)
        g_dec = vn1 - self.keep * vn
        lp, ld = self.lam_pos[pairs], self.lam_dec[pairs]
        psi_pos = (torch.relu(lp + mu * g_pos) ** 2 - lp**2) * self.m_pos[pairs]
        psi_dec = (torch.relu(ld + mu * g_dec) ** 2 - ld**2) * self.m_dec[pairs]
        penalty = (psi_pos.sum() + psi_dec.sum()) / (2.0 * mu * pairs.numel())
        return objective + penalty, objective, n_dir

    def _workspace_gap(self, grad: torch.Tensor) -> torch.Tensor:
        """g_w = δ − cos(∇_uV, u) (N,) at the workspace points from ∂V/∂u (N, d)."""
        radial = (grad * self.u_ws).sum(-1)
        norm = torch.linalg.vector_norm(grad, dim=-1) * self.r_ws
        return self.s.workspace.delta - radial / norm.clamp_min(1e-12)

    def _workspace_penalty(self) -> torch.Tensor:
        """The augmented-Lagrangian term of the workspace condition, all points at once."""
        _, grad = self.net.value_and_gradient_normalised(self.u_ws)  # (N, d)
        g = self._workspace_gap(grad)
        psi = torch.relu(self.lam_ws + self.mu * g) ** 2 - self.lam_ws**2
        return psi.sum() / (2.0 * self.mu * self.lam_ws.numel())

    def _guide_sample(self, rng: np.random.Generator) -> tuple[FloatArray, FloatArray, int]:
        """Guide points (N, d) and their unit guide directions (N, d) for one mini-batch: the
        fresh ones first (how many: the int), then those re-drawn from the ring buffer."""
        assert self.guide is not None
        u, t = self.guide.sample(rng, self.s.guide.points)
        n_fresh = len(u)
        stored = min(self.hard_n, len(self.hard_u))
        if self.s.guide.hard and stored:
            pick = rng.integers(0, stored, self.s.guide.hard)
            u = np.concatenate([u, self.hard_u[pick]])
            t = np.concatenate([t, self.hard_t[pick]])
        return u, t, n_fresh

    def _guide_penalty(self, rng: np.random.Generator) -> tuple[torch.Tensor, int, int]:
        """The weighted guide penalty of one mini-batch (:meth:`_guide_sample`'s points), the
        number of fresh points and how many of them have cos(−∇V, g) <= 0. Stores the fresh
        points that miss the hinge in the ring buffer."""
        u_np, t_np, n_fresh = self._guide_sample(rng)
        u = torch.as_tensor(u_np, dtype=self.dtype, device=self.dev)
        t = torch.as_tensor(t_np, dtype=self.dtype, device=self.dev)
        v, grad = self.net.value_and_gradient_normalised(u)  # (N,), (N, d)
        cos = -(grad * t).sum(-1) / torch.linalg.vector_norm(grad, dim=-1).clamp_min(1e-12)
        if self.s.guide.hard:
            bad = np.flatnonzero(cos[:n_fresh].detach().cpu().numpy() < self.s.guide.delta)
            slots = (self.hard_n + np.arange(len(bad))) % len(self.hard_u)
            self.hard_u[slots], self.hard_t[slots] = u_np[bad], t_np[bad]
            self.hard_n += len(bad)
        ratio = v / torch.linalg.vector_norm(u, dim=-1).clamp_min(TINY)  # V/‖u‖
        penalty = (
            torch.relu(self.s.guide.delta - cos).mean()
            + torch.relu(self.s.guide.positivity - ratio).mean()
        )
        return self.s.guide.weight * penalty, n_fresh, int((cos[:n_fresh] <= 0).sum())

    def run_epoch(
        self, rng: np.random.Generator, epoch: int, guide_rng: np.random.Generator | None = None
    ) -> tuple[float, float]:
        """One pass of Adam over the mini-batches: (mean loss, mean objective)."""
        self.net.train()
        loss_sum = obj_sum = 0.0
        n_loss = n_obj = 0
        n_guide = bad_guide = 0
        mini_batches = batches(self.data, self.batch_size, rng)
        for k, (rows_np, local_np, pairs_np) in enumerate(mini_batches):
            rows = torch.as_tensor(rows_np, device=self.dev)
            local = torch.as_tensor(local_np, device=self.dev)
            pairs = torch.as_tensor(pairs_np, device=self.dev)
            loss, objective, n_dir = self._batch_loss(rows, local, pairs)
            if k == 0 and self.lam_ws.numel():
                # The workspace term joins the epoch's first mini-batch, full batch: one
                # extra network pass per epoch however many mini-batches there are.
                loss = loss + self._workspace_penalty()
            if self.guide is not None and guide_rng is not None:
                penalty, n_g, bad_g = self._guide_penalty(guide_rng)
                loss = loss + penalty
                n_guide += n_g
                bad_guide += bad_g
            value = float(loss.detach())
            if not math.isfinite(value):
                raise TrainingError(
                    f"the training loss became {value} at epoch {epoch + 1} (objective "
                    f"{float(objective.detach())}, μ {self.mu:.3g}); lower lr or check the data"
                )
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            loss_sum += value * pairs.numel()
            n_loss += pairs.numel()
            obj_sum += float(objective.detach()) * n_dir
            n_obj += n_dir
        self.guide_bad = bad_guide / max(n_guide, 1)
        return loss_sum / max(n_loss, 1), obj_sum / max(n_obj, 1)

    def check_and_update(self) -> tuple[int, int, int, float]:
        """Evaluate every constraint on the full set, then update λ and μ.

        Returns the checked violation counts (V(x_n) <= 0; V(x_{n+1}) > (1 − ε) V(x_n);
        ∇V·(x − x_g) <= 0 at the workspace points) and the largest violation of the training
        constraints (with margins).
        """
        c = self.s.constraints
        self.net.eval()
        with torch.no_grad():
            step = 65536
            v = torch.cat(
                [
                    self.net.value_normalised(self.u[i : i + step])
                    for i in range(0, len(self.u), step)
                ]
            )  # (M,)
            vn, vn1 = v[self.pair_row], v[self.pair_row + 1]  # (P,)
            g_pos = torch.where(self.m_pos, c.positivity_margin * self.radius - vn, 0.0)
            g_dec = torch.where(self.m_dec, vn1 - self.keep * vn, 0.0)
            n_pos = int((self.m_pos & (vn <= 0)).sum())
            n_dec = int((self.m_dec & (vn1 > (1.0 - c.epsilon) * vn)).sum())
            # The inequality augmented-Lagrangian update.
            self.lam_pos = torch.clamp(self.lam_pos + self.mu * g_pos, min=0.0)
            self.lam_dec = torch.clamp(self.lam_dec + self.mu * g_dec, min=0.0)
            n_ws, g_ws_max = 0, 0.0
            if self.lam_ws.numel():
                _, grad = self.net.value_and_gradient_normalised(self.u_ws)
                g_ws = self._workspace_gap(grad)
                n_ws = int((g_ws >= self.s.workspace.delta).sum())  # cos <= 0
                g_ws_max = float(g_ws.max())
                self.lam_ws = torch.clamp(self.lam_ws + self.mu * g_ws, min=0.0)
        violation = max(float(g_pos.max()), float(g_dec.max()), g_ws_max, 0.0)
        if violation > c.violation_shrink * self.last_violation:
            self.mu = min(c.mu_max, self.mu * c.mu_growth)
        self.last_violation = violation
        return n_pos, n_dec, n_ws, violation
