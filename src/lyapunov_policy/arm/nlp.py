"""The NLP of the joint-space optimizer (:class:`~lyapunov_policy.arm.trajopt.ArmPlanner`).

Three kinds of blocks make it up, each a CasADi function of its local variables built once per
planner (:class:`NLPBuilder`): a segment (the objective term, the joint-speed rows and the held
orientation), the goal, and one separating hyperplane per (segment, hull, obstacle) pair (the
link and payload clearance). A solve maps them over its instances and scatters their nonzeros
into IPOPT's sparse gradient, Jacobian and Hessian of the Lagrangian
(docs/shelf.md#joint-space-trajectory-optimization).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.clearance import RobotClearance
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.scene.scene import Scene

IntArray = NDArray[np.intp]
Pair = tuple[int, int, int]  # (segment, moving hull, obstacle)
#: One block instance group: (block, its z (MX), z's global variable indices (len(z), count),
#: its data arguments, whether it holds the objective).
Instance = tuple["Block", Any, IntArray, list[Any], bool]


@dataclass(frozen=True, eq=False)
class Block:
    """One kind of block of the joint-space NLP as CasADi functions of its local variables z
    (built once per planner, mapped over the block's instances in each solve), with the local
    sparsity of its derivatives."""

    value: Any  # (z, *data) -> (f (1, 1), g (m, 1))
    first: Any  # (z, *data) -> (f, g, ∇f (len(z), 1) dense, nonzeros of ∂g/∂z)
    second: Any  # (z, *data, σ, λ (m, 1)) -> nonzeros of triu ∇²_zz (σ f + λ·g)
    n_g: int  # m, constraint rows of one instance
    jac: tuple[IntArray, IntArray]  # local (row, col) of the ∂g/∂z nonzeros
    hess: tuple[IntArray, IntArray]  # local (row, col) of the triu Hessian nonzeros


def make_block(name: str, z: Any, f: Any, g: Any, data: tuple[Any, ...] = ()) -> Block:
    """The :class:`Block` of objective term ``f`` and constraints ``g`` (SX in ``z``, ``data``)."""
    import casadi as ca

    sigma = ca.SX.sym("sigma")
    lam = ca.SX.sym("lam", g.shape[0])
    jac: Any = ca.jacobian(g, z)
    hess: Any = ca.triu(ca.hessian(sigma * f + ca.dot(lam, g), z)[0])
    grad = ca.densify(ca.gradient(f, z))
    jr, jc = jac.sparsity().get_triplet()
    hr, hc = hess.sparsity().get_triplet()
    return Block(
        ca.Function(f"{name}_value", [z, *data], [f, g]),
        ca.Function(f"{name}_first", [z, *data], [f, g, grad, jac.nz[:]]),
        ca.Function(f"{name}_second", [z, *data, sigma, lam], [hess.nz[:]]),
        int(g.shape[0]),
        (np.asarray(jr, dtype=np.intp), np.asarray(jc, dtype=np.intp)),
        (np.asarray(hr, dtype=np.intp), np.asarray(hc, dtype=np.intp)),
    )


def _scatter(
    values: list[Any], rows: list[IntArray], cols: list[IntArray], shape: tuple[int, int]
) -> Any:
    """Sparse MX matrix of ``shape`` whose entry (r, c) is the sum of the ``values`` nonzeros
    placed there (entries with a negative index, the fixed start, are dropped).

    ``values`` are MX column vectors, ``rows``/``cols`` their global indices (same lengths)."""
    import casadi as ca

    v = ca.vertcat(*values)
    r, c = np.concatenate(rows), np.concatenate(cols)
    keep = np.flatnonzero((r >= 0) & (c >= 0))
    key = c[keep].astype(np.int64) * shape[0] + r[keep]  # column-major: CCS order once sorted
    unique, slot = np.unique(key, return_inverse=True)
    gather = ca.DM(ca.Sparsity.triplet(len(unique), v.shape[0], slot.tolist(), keep.tolist()), 1.0)
    sp = ca.Sparsity.triplet(
        shape[0], shape[1], (unique % shape[0]).tolist(), (unique // shape[0]).tolist()
    )
    return ca.MX(sp, ca.mtimes(gather, v))


@dataclass(frozen=True, eq=False)
class NLP:
    """One solve's NLP (:meth:`NLPBuilder.build`): CasADi expressions, assembled derivatives,
    bounds and the starting point."""

    problem: dict[str, Any]  # nlpsol's {"x", "p", "f", "g"}, MX
    derivatives: dict[str, Any]  # nlpsol's "grad_f", "jac_g", "hess_lag" options (Functions)
    p: FloatArray  # (n,) q[0], rad
    x0: FloatArray  # (n·N + 4·P,) q[1..N], then (a, b) per pair
    lbx: FloatArray
    ubx: FloatArray
    lbg: FloatArray
    ubg: FloatArray
    order: list[Pair]  # the pairs in the order of their (a, b) in x


class NLPBuilder:
    """Builds the NLP of each solve for ``robot`` in ``scene`` with N segments: its blocks and
    their derivatives are CasADi functions built on first use and kept for every solve.

    ``clearance`` gives the moving hulls, their stacked vertex rows and the obstacles' padded
    vertices; ``joint_regularization`` is λ of the objective, ``sweep_margin`` (m) the extra
    clearance the hyperplane rows ask for."""

    def __init__(
        self,
        robot: RobotModel,
        scene: Scene,
        clearance: RobotClearance,
        N: int,
        joint_regularization: float,
        sweep_margin: float,
    ) -> None:
        self.robot, self.scene, self.clearance, self.N = robot, scene, clearance, N
        self.joint_regularization = joint_regularization
        self.sweep_margin = sweep_margin
        self._fk: Any = None
        self._blocks: dict[Any, Block] = {}

    # -- blocks ------------------------------------------------------------------------------
    def casadi_fk(self) -> Any:
        """CasADi function q -> (stacked hull vertices (V, 3), payload centre (3,), R (3, 3))."""
        if self._fk is None:
            import casadi as ca

            q = ca.SX.sym("q", self.robot.n_joints)
            tf = self.robot.casadi_forward_kinematics(q)
            verts = []
            c = self.clearance
            for h, i in zip(c.hulls, c.frames, strict=True):
                t = tf[i]
                verts.append(
                    ca.DM(h.vertices) @ t[:3, :3].T + ca.repmat(t[:3, 3].T, len(h.vertices), 1)
                )
            f = tf[-1]
            p = f[:3, :3] @ ca.DM(self.robot.payload.offset) + f[:3, 3]
            self._fk = ca.Function("arm_fk", [q], [ca.vertcat(*verts), p, f[:3, :3]])
        return self._fk

    def block(self, kind: Any) -> Block:
        """The block ``"segment"`` (:meth:`_segment_block`), ``"goal"`` (:meth:`_goal_block`)
        or ``(k, m)`` (:meth:`_pair_block`), built on first use."""
        if kind not in self._blocks:
            if kind == "segment":
                self._blocks[kind] = self._segment_block()
            elif kind == "goal":
                self._blocks[kind] = self._goal_block()
            else:
                self._blocks[kind] = self._pair_block(*kind)
        return self._blocks[kind]

    def _ends(self) -> tuple[Any, ...]:
        """(qa, qb, va, pa, vb, pb, rb): the joints at both ends of a segment (SX (n,)) and the
        CasADi FK of each (hull vertices, payload centre; the rotation at qb)."""
        import casadi as ca

        n = self.robot.n_joints
        fk = self.casadi_fk()
        qa, qb = ca.SX.sym("qa", n), ca.SX.sym("qb", n)
        va, pa, _ = fk(qa)
        vb, pb, rb = fk(qb)
        return qa, qb, va, pa, vb, pb, rb

    def _segment_block(self) -> Block:
        """z = [q[n], q[n+1]]: the objective term ‖Δp‖² + λ‖Δq‖², the joint-speed rows Δq and
        the held orientation at q[n+1] (three off-diagonal entries of R_heldᵀ R)."""
        import casadi as ca

        qa, qb, _, pa, _, pb, rb = self._ends()
        obj = ca.sumsqr(pb - pa) + self.joint_regularization * ca.sumsqr(qb - qa)
        g = qb - qa
        if self.robot.hold_orientation:  # (an arm of fewer joints carries it as it comes)
            m = ca.DM(self.robot.payload_rotation.T) @ rb  # identity when the orientation is held
            g = ca.vertcat(g, m[1, 0], m[2, 0], m[2, 1])
        return make_block("segment", ca.vertcat(qa, qb), obj, g)

    def _goal_block(self) -> Block:
        """z = q[N]: p(q[N]) − x_g."""
        import casadi as ca

        _, qb, _, _, _, pb, _ = self._ends()
        return make_block("goal", qb, ca.SX(0), pb - ca.DM(self.scene.goal))

    def _pair_block(self, k: int, n_c: int) -> Block:
        """Clearance of moving hull k (a link or the payload) from an obstacle of ``n_c``
        vertices: z = [q[n], q[n+1], a, b], data: the (n_c, 3) obstacle vertices c; rows ‖a‖²,
        the hull's vertex rows a·v − b at both ends, the obstacle's rows a·c − b."""
        import casadi as ca

        qa, qb, va, _, vb, _, _ = self._ends()
        ab, c = ca.SX.sym("ab", 4), ca.SX.sym("c", n_c, 3)
        a, b = ab[:3], ab[3]
        lo, hi = int(self.clearance.rows[k]), int(self.clearance.rows[k + 1])
        g = ca.vertcat(ca.sumsqr(a), va[lo:hi, :] @ a - b, vb[lo:hi, :] @ a - b, c @ a - b)
        return make_block(f"pair_{k}_{n_c}", ca.vertcat(qa, qb, ab), ca.SX(0), g, (c,))

    # -- one solve's NLP -----------------------------------------------------------------------
    def build(
        self,
        guess: FloatArray,
        dt: float,
        pairs: list[Pair],
        planes: dict[Pair, tuple[FloatArray, float]],
        d_start: FloatArray,
    ) -> NLP:
        """The NLP with hyperplanes for ``pairs``, started at ``guess`` (N+1, n) and ``planes``
        (a (3,), b per pair), dt in s. ``d_start`` (hulls, obstacles) is the clearance at
        guess[0] (m; it needs to be exact only where below d_safe + sweep_margin)."""
        import casadi as ca

        n, N = self.robot.n_joints, self.N
        n_c = self.clearance.obstacle_vertex_counts
        # Pairs grouped by block kind (hull, obstacle vertex count): one map call per group.
        order = sorted(pairs, key=lambda key: (key[1], n_c[key[2]], key))
        P = len(order)
        x = ca.MX.sym("x", n * N + 4 * P)
        p = ca.MX.sym("p", n)  # q[0]
        lam_f = ca.MX.sym("lam_f")
        q = ca.horzcat(p, ca.reshape(x[: n * N], n, N))  # (n, N+1): column i is q[i]
        ab = ca.reshape(x[n * N :], 4, P)
        var_q = np.hstack([np.full((n, 1), -1), np.arange(n * N).reshape(N, n).T])  # (n, N+1)
        var_ab = (n * N + np.arange(4 * P)).reshape(P, 4).T  # (4, P)
        instances = self._instances(q, ab, var_q, var_ab, order)
        f, g, derivatives = self._assemble(instances, x, p, lam_f)
        x0, lbx, ubx, lbg, ubg = self._bounds(guess, dt, order, planes, d_start)
        return NLP(
            {"x": x, "p": p, "f": f, "g": g},
            derivatives,
            guess[0].copy(),
            x0,
            lbx,
            ubx,
            lbg,
            ubg,
            order,
        )

    def _instances(
        self, q: Any, ab: Any, var_q: IntArray, var_ab: IntArray, order: list[Pair]
    ) -> list[Instance]:
        """The block instances: every segment, the goal, then the pairs of ``order`` grouped by
        block kind; q (n, N+1) and ab (4, P) are the MX variables, var_q / var_ab their global
        indices (-1: the fixed q[0])."""
        import casadi as ca

        N, n_c = self.N, self.clearance.obstacle_vertex_counts
        obs_v = self.clearance.obstacle_vertices
        instances: list[Instance] = [
            (
                self.block("segment"),
                ca.vertcat(q[:, :N], q[:, 1:]),
                np.vstack([var_q[:, :N], var_q[:, 1:]]),
                [],
                True,
            ),
            (self.block("goal"), q[:, N], var_q[:, N:], [], False),
        ]
        P, start = len(order), 0
        while start < P:
            kind = (order[start][1], n_c[order[start][2]])
            stop = start
            while stop < P and (order[stop][1], n_c[order[stop][2]]) == kind:
                stop += 1
            seg = np.array([key[0] for key in order[start:stop]])
            cv = np.hstack([obs_v[key[2], : kind[1]] for key in order[start:stop]])
            instances.append(
                (
                    self.block(kind),
                    ca.vertcat(q[:, seg.tolist()], q[:, (seg + 1).tolist()], ab[:, start:stop]),
                    np.vstack([var_q[:, seg], var_q[:, seg + 1], var_ab[:, start:stop]]),
                    [ca.DM(cv)],
                    False,
                )
            )
            start = stop
        return instances

    def _assemble(
        self, instances: list[Instance], x: Any, p: Any, lam_f: Any
    ) -> tuple[Any, Any, dict[str, Any]]:
        """(f, g, derivatives): the objective and constraints (MX) of the mapped blocks, and
        nlpsol's "grad_f", "jac_g", "hess_lag" Functions with the blocks' nonzeros scattered to
        their global (row, column)."""
        import casadi as ca

        n_g = sum(blk.n_g * var.shape[1] for blk, _, var, _, _ in instances)
        lam_g = ca.MX.sym("lam_g", n_g)
        f: Any = 0
        f_first: Any = 0
        g, g_first, grad = [], [], []
        jac: tuple[list[Any], list[IntArray], list[IntArray]] = ([], [], [])
        hess: tuple[list[Any], list[IntArray], list[IntArray]] = ([], [], [])
        grad_at: list[IntArray] = []
        row = 0
        for blk, z, var, data, objective in instances:
            count = var.shape[1]
            rows = row + blk.n_g * np.arange(count)  # first row of each instance
            fv, gv = blk.value.map(count)(z, *data)
            f1, g1, gr, jnz = blk.first.map(count)(z, *data)
            lam = ca.reshape(lam_g[row : row + blk.n_g * count], blk.n_g, count)
            hnz = blk.second.map(count)(z, *data, lam_f, lam)
            g.append(ca.vec(gv))
            g_first.append(ca.vec(g1))
            if objective:
                f = ca.sum2(fv)
                f_first = ca.sum2(f1)
                grad.append(ca.vec(gr))
                grad_at.append(var.ravel(order="F"))
            jr, jc = blk.jac
            jac[0].append(ca.vec(jnz))
            jac[1].append((jr[:, None] + rows[None, :]).ravel(order="F"))
            jac[2].append(var[jc].ravel(order="F"))
            hr, hc = blk.hess
            hess[0].append(ca.vec(hnz))
            hi, hj = var[hr].ravel(order="F"), var[hc].ravel(order="F")
            hess[1].append(np.minimum(hi, hj))  # upper triangle: local order is global order
            hess[2].append(np.maximum(hi, hj))
            row += blk.n_g * count
        n_x = x.shape[0]
        zeros = [np.zeros_like(v) for v in grad_at]
        derivatives = {
            "grad_f": ca.Function(
                "grad_f",
                [x, p],
                [f_first, ca.densify(_scatter(grad, grad_at, zeros, (n_x, 1)))],
                ["x", "p"],
                ["f", "grad_f_x"],
            ),
            "jac_g": ca.Function(
                "jac_g",
                [x, p],
                [ca.vertcat(*g_first), _scatter(*jac, (n_g, n_x))],
                ["x", "p"],
                ["g", "jac_g_x"],
            ),
            "hess_lag": ca.Function(
                "hess_lag",
                [x, p, lam_f, lam_g],
                [_scatter(*hess, (n_x, n_x))],
                ["x", "p", "lam_f", "lam_g"],
                ["triu_hess_gamma_x_x"],
            ),
        }
        return f, ca.vertcat(*g), derivatives

    def _bounds(
        self,
        guess: FloatArray,
        dt: float,
        order: list[Pair],
        planes: dict[Pair, tuple[FloatArray, float]],
        d_start: FloatArray,
    ) -> tuple[FloatArray, ...]:
        """(x0, lbx, ubx, lbg, ubg): the starting point and the bounds, in the variable and row
        order of :meth:`build` (segments, goal, pair groups)."""
        r, N, P = self.robot, self.N, len(order)
        n_c = self.clearance.obstacle_vertex_counts
        rows = self.clearance.rows
        target = self.scene.safety_distance + self.sweep_margin
        lim = r.max_speed * dt
        rot = np.zeros(3 if r.hold_orientation else 0)  # the held orientation's rows
        lbg = [np.tile(np.concatenate([-lim, rot]), N), np.zeros(3)]
        ubg = [np.tile(np.concatenate([lim, rot]), N), np.zeros(3)]
        w0_ab = np.zeros((4, P))
        for c, key in enumerate(order):
            seg_c, k, j = key
            n_v = int(rows[k + 1] - rows[k])
            # A valid start may sit closer than d_safe + margin: never ask for more than it has.
            lo = target if seg_c > 0 else min(target, float(d_start[k, j]) - 1e-6)
            lbg.append(
                np.concatenate(
                    [[-np.inf], np.full(n_v, lo), np.full(n_v, target), [-np.inf] * n_c[j]]
                )
            )
            ubg.append(np.concatenate([[1.0], np.full(2 * n_v, np.inf), np.zeros(n_c[j])]))
            a0, b0 = planes[key]
            w0_ab[:3, c], w0_ab[3, c] = a0, b0
        lbx = np.concatenate([np.tile(r.lower, N), np.tile([-1.0, -1.0, -1.0, -np.inf], P)])
        ubx = np.concatenate([np.tile(r.upper, N), np.tile([1.0, 1.0, 1.0, np.inf], P)])
        x0 = np.concatenate([guess[1:].ravel(), w0_ab.ravel(order="F")])
        return x0, lbx, ubx, np.concatenate(lbg), np.concatenate(ubg)


__all__ = ["NLP", "Block", "NLPBuilder", "Pair", "make_block"]
