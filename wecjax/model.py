"""State-space models ``rhs(t, y, args)`` with ``args = (params, excitation)``.

Three models share the buoy and radiation; they differ in the power take-off:

* :class:`Compressible` — the paper's 13-state model (eqs. 7-22, typos fixed; SPEC section 1).
* :class:`CompressibleAsPrinted` — a diagnostic: eq. 21's misprinted lower-chamber volume.
* :class:`CompressibleValveDynamics` — check valves with cracking pressure and opening time.
* :class:`Incompressible` — Falcao (2007): no chamber pressures; the buoy sticks (V = 0) while
  the net force cannot open the valves. A switched (Karnopp 1985) formulation, see the class.
* :class:`LinearDamper` — a linear PTO F = c V + k X, for validation against the frequency domain.

States are flat float64 vectors in SI units; ``state_names`` lists them and ``state_scale``
gives each one's typical magnitude, used by :func:`wecjax.simulate` to make tolerances mean
the same for pressures (1e7 Pa) and displacements (1 m).
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from . import pto
from .fused.structure import LowRank, Structure
from .params import WEC
from .waves import ExcitationHistory

__all__ = ["AbstractModel", "Compressible", "CompressibleAsPrinted", "CompressibleValveDynamics", "Incompressible", "LinearDamper", "LinearBlock", "assemble"]


class LinearBlock(NamedTuple):
    """States r of a model that form a linear subsystem with constant coefficients, coupled to
    the other states through one of them each way (the radiation states: driven by V, felt
    through dV/dt). In the Jacobian J = d rhs / dy:

    * the columns of r are the same at every t and y: ``columns`` (n, k);
    * rows r have non-zero entries outside the block only in the column of ``input``;
    * columns r have non-zero entries outside the block only in the row of ``output``.

    The fused integrator (:func:`wecjax.fused.integrate_batch`) then takes tangents only
    along the other states when it forms J, and inverts its Newton matrix by the Schur
    complement of the block, whose coupling is then rank one
    (:func:`wecjax.fused.block_inverse`).

    Attributes:
        indices: the block's states (a tuple of distinct ints).
        columns: d rhs / dy_r, shape (n, k).
        input, output: the state indices described above (outside the block).
    """

    indices: tuple
    columns: jax.Array
    input: int
    output: int


def assemble(*pieces) -> jax.Array:
    """The concatenation of scalars and 1-d arrays, written piece by piece into a zero vector by
    ``lax.dynamic_update_slice`` instead of ``jnp.concatenate``: the same values, differently fused.

    XLA fuses a concatenate with everything that produces its operands into one loop over the
    output's elements, and evaluates each element's whole expression, so a quantity that feeds
    several rows (the accumulator pressures feed five rates of the compressible model, through
    ``exp`` and ``log``) is evaluated once per row. Each ``dynamic_update_slice`` is instead
    written in place by a loop of its own, and an expensive producer that several of them use is
    evaluated once. Measured on the compressible model's rhs inside the fused solver's kernel
    (32 lanes): 53 against 158 ns per lane and evaluation."""
    pieces = [jnp.atleast_1d(p) for p in pieces]
    if not pieces or any(p.ndim != 1 for p in pieces):
        raise ValueError(f"assemble takes scalars and 1-d arrays, got shapes {[p.shape for p in pieces]}")
    out = jnp.zeros(sum(p.shape[0] for p in pieces), jnp.result_type(*pieces))
    start = 0
    for p in pieces:
        out = jax.lax.dynamic_update_slice(out, p.astype(out.dtype), (start,))
        start += p.shape[0]
    return out


def _radiation_states(params: WEC) -> int:
    return params.body.radiation.B.shape[0]


def _hydro_forces(t, x, v, z, params: WEC, excitation: ExcitationHistory):
    """Excitation - radiation memory - hydrostatics [N], and dz/dt."""
    rad = params.body.radiation
    # C z and A z as element-wise sums, not matmuls: vmapped over lanes, XLA:CPU runs a tiny dot
    # as its own kernel (one product per lane) and fuses nothing across it. Measured 12-17 % off
    # a fused Kvaerno4 step (32 lanes) and 12 % off a vmapped diffrax solve (8 lanes).
    force = excitation(t) - jnp.sum(rad.C * z) - params.body.hydrostatic_stiffness * x
    return force, sum(rad.A[:, j] * z[j] for j in range(z.shape[0])) + rad.B * v


class AbstractModel(eqx.Module):
    """A WEC model: ``rhs``, ``initial_state``, ``state_names``, ``state_scale``, ``observables``."""

    name: ClassVar[str]

    def state_names(self, params: WEC) -> tuple[str, ...]:
        raise NotImplementedError

    def rhs(self, t, y, args):
        raise NotImplementedError

    def initial_state(self, params: WEC):
        raise NotImplementedError

    def state_scale(self, params: WEC):
        raise NotImplementedError

    def observables(self, t, y, params: WEC, excitation: ExcitationHistory) -> dict:
        """Derived quantities at one time (vmap over a trajectory): pressures [Pa], forces [N]."""
        raise NotImplementedError

    def jacobian_structure(self, params: WEC) -> Structure:
        """What is known of d rhs / dy besides the rhs, for the fused integrator
        (:class:`wecjax.fused.Structure`; its functions take ``(y, _)``, ``(t, y, _)`` and
        ``(drops, compliances, _)`` in the model's own units): nothing, unless a model says more
        (see :meth:`Compressible.jacobian_structure`)."""
        return Structure()


def _steady_motor_speed(params: WEC):
    """omega_m with zero shaft acceleration at the initial accumulator pressures (no loss torque:
    a first estimate that the motor's own dynamics correct within a few J/R_g)."""
    m = params.motor
    dp = params.hp.initial_pressure - params.lp.initial_pressure
    return m.displacement * dp / jnp.maximum(m.generator_damping, 1e-12)


class Compressible(AbstractModel):
    """The compressible-oil model. State: X, V, z (n), P_A, P_B, omega_m, Q_HP, Q_LP.

    (m + A_inf) dV/dt = F_exc - C z - S X - F_m - F_f - F_end
    dP_A/dt = beta/V_A (q_A1 + q_A2 + A_p V),  dP_B/dt = beta/V_B (q_B1 + q_B2 - alpha A_p V)
    J d(omega_m)/dt = D_m (P_HP - P_LP) - R_g omega_m - tau_l
    dQ_HP/dt = -q_A1 - q_B1 - q_m,  dQ_LP/dt = q_m - q_A2 - q_B2
    """

    name: ClassVar[str] = "compressible"

    def state_names(self, params):
        n = _radiation_states(params)
        return ("X", "V", *(f"z{i + 1}" for i in range(n)), "P_A", "P_B", "omega_m", "Q_HP", "Q_LP")

    def _unpack(self, y, params):
        n = _radiation_states(params)
        return y[0], y[1], y[2 : 2 + n], y[2 + n], y[3 + n], y[4 + n], y[5 + n], y[6 + n]

    @staticmethod
    def _valve_drops(p_a, p_b, p_hp, p_lp):
        """Pressure drops across the valves A1 (A to HP), A2 (LP to A), B1, B2 in their flow direction."""
        return p_a - p_hp, p_lp - p_a, p_b - p_hp, p_lp - p_b

    def _valve_flows(self, p_a, p_b, p_hp, p_lp, params):
        valve, oil = params.valve, params.oil
        d_a1, d_a2, d_b1, d_b2 = self._valve_drops(p_a, p_b, p_hp, p_lp)
        q_a1 = -pto.valve_flow(d_a1, valve, oil)
        q_a2 = pto.valve_flow(d_a2, valve, oil)
        q_b1 = -pto.valve_flow(d_b1, valve, oil)
        q_b2 = pto.valve_flow(d_b2, valve, oil)
        return q_a1, q_a2, q_b1, q_b2

    def _drops(self, y, params):
        _, _, _, p_a, p_b, _, q_hp, q_lp = self._unpack(y, params)
        p_hp = pto.accumulator_pressure(q_hp, params.hp)
        p_lp = pto.accumulator_pressure(q_lp, params.lp)
        return assemble(*self._valve_drops(p_a, p_b, p_hp, p_lp))

    def _valve_states(self, params):
        """The indices of P_A, P_B, Q_HP and Q_LP in the state: the only states the valves' flows
        enter and their pressure drops depend on."""
        n = _radiation_states(params)
        return 2 + n, 3 + n, 5 + n, 6 + n

    def low_rank_switches(self, y, params):
        """The valves' slopes dq/d(dp) [m^3/s/Pa] (0 while shut), as in :meth:`low_rank_jacobian`,
        and their pressure drops dp [Pa] in the flow direction (a valve is open where dp > 0)."""
        drops = self._drops(y, params)
        return jax.vmap(jax.grad(lambda dp: pto.valve_flow(dp, params.valve, params.oil)))(drops), drops

    def low_rank_balance(self, drops, compliances, params):
        """The valves' flows dq [m^3/s] in their flow direction (:meth:`low_rank_switches`'s order
        and sign) at the balance q = valve_flow(drops + compliances q) (:func:`wecjax.pto.valve_balance`):
        where the fused integrator's Newton iteration lands each valve, its drop [Pa] at no flow
        and compliance [Pa s/m^3] from the linearised stage equation."""
        return pto.valve_balance(drops, compliances, params.valve, params.oil)

    def low_rank_jacobian(self, y, params):
        """The check valves' part of the Jacobian of ``rhs``: (kappa, a, b) with
        d rhs / dy = (the rest) + a diag(kappa) b^T (the rest still depends on the flows, through
        d(beta/V)/dX, but continuously), where kappa (4,) are the valves' slopes
        dq/d(dp) [m^3/s/Pa] (0 while shut; they jump as a valve opens), a (n, 4) the
        rhs's derivatives in each valve's flow and b (n, 4) the gradients of each valve's
        pressure drop. Valve order A1 (A to HP), A2 (LP to A), B1 (B to HP), B2 (LP to B).
        Used by the fused integrator to correct its Newton matrix when valves switch."""
        i_pa, i_pb, i_hp, i_lp = self._valve_states(params)
        va, vb = pto.chamber_volumes(y[0], params.cylinder)
        p_a, p_b = y[i_pa], y[i_pb]
        ka, kb = pto.effective_bulk_modulus(p_a, params.oil) / va, pto.effective_bulk_modulus(p_b, params.oil) / vb
        a = jnp.zeros((y.shape[0], 4), y.dtype)
        a = a.at[i_pa, 0].set(-ka).at[i_hp, 0].set(1.0)  # A1: flow out of A into HP
        a = a.at[i_pa, 1].set(ka).at[i_lp, 1].set(-1.0)  # A2: out of LP into A
        a = a.at[i_pb, 2].set(-kb).at[i_hp, 2].set(1.0)  # B1
        a = a.at[i_pb, 3].set(kb).at[i_lp, 3].set(-1.0)  # B2
        return self.low_rank_switches(y, params)[0], a, jax.jacfwd(self._drops)(y, params).T

    def jacobian(self, t, y, params):
        """d rhs / dy (n, n) at (t, y) [SI units of each rate per unit of each state], assembled
        from the derivatives of the model's scalar laws (valve flow, accumulator pressure,
        chamber pressure rates, friction, end stop, motor), each taken by a one-tangent jvp of
        the law itself, so that it is the same matrix as ``jax.jacfwd(rhs)`` (including the
        one-sided conventions of ``jnp.maximum`` at a valve's kink and at the volume floors)
        at a fraction of its cost: 13 tangents through the whole rhs (7 with the radiation
        block's columns given) against a few scalar ones.
        The excitation depends on t alone, so it does not enter."""
        x, v, z, p_a, p_b, w_m, q_hp, q_lp = self._unpack(y, params)
        cyl, body, oil = params.cylinder, params.body, params.oil
        rad = body.radiation
        nr = z.shape[0]
        one = jnp.ones_like(x)

        def d(fn, *xs):  # the derivatives of fn in each of its scalar arguments, one jvp each
            return [jax.jvp(fn, xs, tuple(one if j == i else jnp.zeros_like(a) for j, a in enumerate(xs)))[1] for i in range(len(xs))]

        p_hp, (dp_hp,) = pto.accumulator_pressure(q_hp, params.hp), d(lambda q: pto.accumulator_pressure(q, params.hp), q_hp)
        p_lp, (dp_lp,) = pto.accumulator_pressure(q_lp, params.lp), d(lambda q: pto.accumulator_pressure(q, params.lp), q_lp)
        k_a1, k_a2, k_b1, k_b2 = self.low_rank_switches(y, params)[0]  # the valves' slopes dq/d(dp)
        q_a1, q_a2, q_b1, q_b2 = self._valve_flows(p_a, p_b, p_hp, p_lp, params)
        rates = lambda xx, vv, qa, qb, pa, pb: jnp.stack(pto.chamber_pressure_rates(xx, vv, qa, qb, pa, pb, cyl, oil))  # noqa: E731
        ra_x, ra_v, ra_qa, ra_qb, ra_pa, ra_pb = d(rates, x, v, q_a1 + q_a2, q_b1 + q_b2, p_a, p_b)  # each (dP_A/dt, dP_B/dt)
        mass = body.mass + body.added_mass_inf
        fe_x, fe_v = d(lambda xx, vv: pto.end_stop_force(xx, vv, params.end_stop), x, v)
        (ff_v,) = d(lambda vv: pto.friction_force(vv, params.friction), v)
        fm_a, fm_b = d(lambda pa, pb: pto.pto_force(pa, pb, cyl), p_a, p_b)
        mw_w, mw_hp, mw_lp = d(lambda w, ph, pl: pto.motor_acceleration(w, ph, pl, params.motor), w_m, p_hp, p_lp)
        (qm_w,) = d(lambda w: pto.motor_flow(w, params.motor), w_m)
        # The shared scalars written once (assemble), so the matrix below only reads them.
        sh = assemble(
            k_a1, k_a2, k_b1, k_b2, dp_hp, dp_lp, ra_x, ra_v, ra_qa[0], ra_qb[1], fe_x, fe_v, ff_v, fm_a, fm_b, mw_w, mw_hp, mw_lp, qm_w, ra_pa[0], ra_pb[1]
        )
        (k_a1, k_a2, k_b1, k_b2, dp_hp, dp_lp, ra_xa, ra_xb, ra_va, ra_vb, ga, gb, fe_x, fe_v, ff_v, fm_a, fm_b, mw_w, mw_hp, mw_lp, qm_w, ra_papa, ra_pbpb) = (
            sh[i] for i in range(23)
        )
        zero = jnp.zeros_like(x)
        i_x, i_v, i_pa, i_pb, i_w, i_hp, i_lp = 0, 1, 2 + nr, 3 + nr, 4 + nr, 5 + nr, 6 + nr
        n = 7 + nr

        def row(entries, z_part=None):
            out = [zero] * n
            for j, e in entries.items():
                out[j] = e
            if z_part is not None:
                out[2 : 2 + nr] = list(z_part)
            return jnp.stack(out)

        rows = [
            row({i_v: one}),
            row({i_x: (-body.hydrostatic_stiffness - fe_x) / mass, i_v: -(ff_v + fe_v) / mass, i_pa: -fm_a / mass, i_pb: -fm_b / mass}, -rad.C / mass),
        ]
        rows += [row({i_v: rad.B[r]}, rad.A[r]) for r in range(nr)]
        rows += [
            row({i_x: ra_xa, i_v: ra_va, i_pa: ra_papa - ga * (k_a1 + k_a2), i_hp: ga * k_a1 * dp_hp, i_lp: ga * k_a2 * dp_lp}),
            row({i_x: ra_xb, i_v: ra_vb, i_pb: ra_pbpb - gb * (k_b1 + k_b2), i_hp: gb * k_b1 * dp_hp, i_lp: gb * k_b2 * dp_lp}),
            row({i_w: mw_w, i_hp: mw_hp * dp_hp, i_lp: mw_lp * dp_lp}),
            row({i_pa: k_a1, i_pb: k_b1, i_hp: -(k_a1 + k_b1) * dp_hp, i_w: -qm_w}),
            row({i_pa: k_a2, i_pb: k_b2, i_lp: -(k_a2 + k_b2) * dp_lp, i_w: qm_w}),
        ]
        return jnp.stack(rows)

    def low_rank_support(self, params):
        """The states each valve's a_k and b_k can be nonzero in (:meth:`low_rank_jacobian`): its
        chamber's pressure and its accumulator's volume. A1 (P_A, Q_HP), A2 (P_A, Q_LP), B1 (P_B,
        Q_HP), B2 (P_B, Q_LP): a valve's flow leaves or enters only those two, and its pressure
        drop depends only on them (the accumulator's pressure on its volume). Two rows of 13, so
        the fused integrator's Newton correction sums over them instead of contracting the
        zeros (:func:`wecjax.fused.integrate_batch`)."""
        i_pa, i_pb, i_hp, i_lp = self._valve_states(params)
        return ((i_pa, i_hp), (i_pa, i_lp), (i_pb, i_hp), (i_pb, i_lp))

    def linear_block(self, params):
        """The radiation states z: dz/dt = A z + B V, and they enter the rest only through the
        force - C z on the buoy. So d rhs / dz_j is (0, -C_j / (m + A_inf), A[:, j], 0, ...)
        everywhere, V is the block's input and dV/dt its output."""
        n = _radiation_states(params)
        rad, body = params.body.radiation, params.body
        cols = jnp.zeros((7 + n, n), rad.A.dtype)
        cols = cols.at[1].set(-rad.C / (body.mass + body.added_mass_inf)).at[2 : 2 + n].set(rad.A)
        return LinearBlock(indices=tuple(range(2, 2 + n)), columns=cols, input=1, output=1)

    def jacobian_structure(self, params):
        """The valves' switching laws (:meth:`low_rank_jacobian`, :meth:`low_rank_switches`,
        :meth:`low_rank_balance`, :meth:`low_rank_support`), the radiation block
        (:meth:`linear_block`) and the hand-formed :meth:`jacobian`."""
        low_rank = LowRank(
            jacobian=lambda y, _: self.low_rank_jacobian(y, params),
            switches=lambda y, _: self.low_rank_switches(y, params),
            balance=lambda drops, compliances, _: self.low_rank_balance(drops, compliances, params),
            support=self.low_rank_support(params),
        )
        return Structure(low_rank=low_rank, linear_block=self.linear_block(params), jacobian=lambda t, y, _: self.jacobian(t, y, params))

    def rhs(self, t, y, args):
        params, excitation = args
        x, v, z, p_a, p_b, w_m, q_hp, q_lp = self._unpack(y, params)
        cyl, body = params.cylinder, params.body
        p_hp = pto.accumulator_pressure(q_hp, params.hp)
        p_lp = pto.accumulator_pressure(q_lp, params.lp)
        q_a1, q_a2, q_b1, q_b2 = self._valve_flows(p_a, p_b, p_hp, p_lp, params)
        hydro, dz = _hydro_forces(t, x, v, z, params, excitation)
        force = hydro - pto.pto_force(p_a, p_b, cyl) - pto.friction_force(v, params.friction) - pto.end_stop_force(x, v, params.end_stop)
        dv = force / (body.mass + body.added_mass_inf)
        dp_a, dp_b = pto.chamber_pressure_rates(x, v, q_a1 + q_a2, q_b1 + q_b2, p_a, p_b, cyl, params.oil)
        q_m = pto.motor_flow(w_m, params.motor)
        dw = pto.motor_acceleration(w_m, p_hp, p_lp, params.motor)
        return assemble(v, dv, dz, dp_a, dp_b, dw, -q_a1 - q_b1 - q_m, q_m - q_a2 - q_b2)

    def initial_state(self, params):
        """At rest at mid-stroke, both chambers at the LP pressure, accumulators at their
        initial pressures, motor at its steady speed for that pressure difference."""
        n = _radiation_states(params)
        p0 = params.lp.initial_pressure
        q_hp = pto.accumulator_volume_at(params.hp.initial_pressure, params.hp)
        q_lp = pto.accumulator_volume_at(params.lp.initial_pressure, params.lp)
        head = jnp.zeros(2 + n)
        return jnp.concatenate([head, jnp.stack([p0, p0, _steady_motor_speed(params), q_hp, q_lp])])

    def state_scale(self, params):
        n = _radiation_states(params)
        return jnp.concatenate([jnp.ones(2 + n), jnp.array([1e6, 1e6, 100.0, 1e-3, 1e-3])])

    def observables(self, t, y, params, excitation):
        x, v, z, p_a, p_b, w_m, q_hp, q_lp = self._unpack(y, params)
        p_hp = pto.accumulator_pressure(q_hp, params.hp)
        p_lp = pto.accumulator_pressure(q_lp, params.lp)
        va, vb = pto.chamber_volumes(x, params.cylinder)
        return {
            "P_A": p_a,
            "P_B": p_b,
            "P_HP": p_hp,
            "P_LP": p_lp,
            "F_exc": excitation(t),
            "F_m": pto.pto_force(p_a, p_b, params.cylinder),
            # Geometric oil volume V_A + V_B + Q_HP + Q_LP. Its rate is exactly
            # -(V_A dP_A/dt + V_B dP_B/dt)/beta, the oil stored by compression (tested).
            "oil_volume": va + vb + q_hp + q_lp,
            "generator_power": params.motor.generator_damping * w_m**2,
            "omega_m": w_m,
        }


class CompressibleAsPrinted(Compressible):
    """A diagnostic variant, not a model to use: :class:`Compressible` with the lower chamber's
    volume in dP_B/dt as the paper's state-space eq. 21 prints it, V_B = V_B0 - alpha A_p X, instead
    of eq. 10's V_B0 + alpha A_p X (eq. 12 prints a third form, V_A0 + alpha A_p X). It answers
    whether the misprint, had it been in the paper's code, could explain the paper's results
    (docs/hfo.md). The oil-volume observable keeps the geometric volumes, so it is not conserved.
    The fused integrator forms its Jacobian by autodiff for it (no hand-formed parts)."""

    name: ClassVar[str] = "compressible_as_printed"

    def jacobian_structure(self, params):
        """The radiation block alone: the hand-formed parts follow eq. 10's volume, not this rhs."""
        return Structure(linear_block=self.linear_block(params))

    def rhs(self, t, y, args):
        params, _ = args
        dy = super().rhs(t, y, args)
        i_pb = self._valve_states(params)[1]
        cyl = params.cylinder
        vb0 = cyl.chamber_volumes_at_rest[1]
        floor = pto._VOLUME_FLOOR * vb0
        right = jnp.maximum(pto.chamber_volumes(y[0], cyl)[1], floor)
        printed = jnp.maximum(vb0 - cyl.area_ratio * cyl.piston_area * y[0], floor)
        return dy.at[i_pb].multiply(right / printed)


class CompressibleValveDynamics(AbstractModel):
    """:class:`Compressible` with check valves that take time to open and close. State: X, V,
    z (n), P_A, P_B, omega_m, Q_HP, Q_LP, s_A1, s_A2, s_B1, s_B2.

    Each valve is a spring-loaded poppet whose opening s in [0, 1] (the fraction of its flow area)
    follows its pressure drop dp (in the valve's forward direction) with a time constant:

        ds/dt = (s*(dp) - s) / ``opening_time``,   s* = clip((dp - ``cracking_pressure``) / ``opening_pressure``, -eps, 1),

    with eps = ``seat_margin``: a closing poppet is driven a little past its seat, so it reaches
    s = 0 in a finite time (about opening_time ln(1 + 1/eps) from fully open) and stays seated
    while s* <= 0. The flow is s q(|dp|) sign(dp), with q the orifice law of
    :func:`wecjax.pto.valve_flow`: forward through an open valve above its cracking pressure,
    and *backwards* through a valve that has not closed yet when the drop reverses, so that closure
    can be abrupt (a valve that closes while oil flows back). As opening_time, cracking_pressure
    and opening_pressure go to 0 it tends to :class:`Compressible` (tested). The fused integrator
    forms its Jacobian by autodiff for it (no hand-formed hooks).
    """

    name: ClassVar[str] = "compressible_valve_dynamics"
    cracking_pressure: float = 1e5  # Pa
    opening_pressure: float = 2e5  # Pa beyond cracking to open fully
    opening_time: float = 0.01  # s
    seat_margin: float = 0.05  # -

    def state_names(self, params):
        return (*Compressible().state_names(params), "s_A1", "s_A2", "s_B1", "s_B2")

    def _split(self, y, params):
        n = 7 + _radiation_states(params)
        return y[:n], y[n:]

    def valve_flows(self, y, params):
        """The valve part of :meth:`rhs` at the state ``y``: the valves' forward pressure drops dp
        (4,) [Pa], their flows into the chambers (q_A1, q_A2, q_B1, q_B2) [m^3/s] (a valve passes
        oil in proportion to its opening s, backwards while its drop is reversed) and the
        accumulator pressures p_HP, p_LP [Pa]. For inspecting a state; costs one flow law per valve."""
        base, s = self._split(y, params)
        _, _, _, p_a, p_b, _, q_hp, q_lp = Compressible()._unpack(base, params)
        p_hp = pto.accumulator_pressure(q_hp, params.hp)
        p_lp = pto.accumulator_pressure(q_lp, params.lp)
        drops = jnp.stack(Compressible._valve_drops(p_a, p_b, p_hp, p_lp))
        law = pto.valve_flow(jnp.abs(drops), params.valve, params.oil)
        forward = jnp.maximum(s, 0.0) * jnp.sign(drops) * law
        into = forward * jnp.array([-1.0, 1.0, -1.0, 1.0])  # A1, B1 leave their chamber; A2, B2 enter it
        return drops, into, p_hp, p_lp

    def rhs(self, t, y, args):
        params, excitation = args
        base, s = self._split(y, params)
        x, v, z, p_a, p_b, w_m, q_hp, q_lp = Compressible()._unpack(base, params)
        cyl, body = params.cylinder, params.body
        drops, (q_a1, q_a2, q_b1, q_b2), p_hp, p_lp = self.valve_flows(y, params)
        hydro, dz = _hydro_forces(t, x, v, z, params, excitation)
        force = hydro - pto.pto_force(p_a, p_b, cyl) - pto.friction_force(v, params.friction) - pto.end_stop_force(x, v, params.end_stop)
        dv = force / (body.mass + body.added_mass_inf)
        dp_a, dp_b = pto.chamber_pressure_rates(x, v, q_a1 + q_a2, q_b1 + q_b2, p_a, p_b, cyl, params.oil)
        q_m = pto.motor_flow(w_m, params.motor)
        dw = pto.motor_acceleration(w_m, p_hp, p_lp, params.motor)
        target = jnp.clip((drops - self.cracking_pressure) / self.opening_pressure, -self.seat_margin, 1.0)
        ds = (target - s) / self.opening_time
        ds = jnp.where(s <= 0.0, jnp.maximum(ds, 0.0), ds)  # seated: only opening moves it
        return assemble(v, dv, dz, dp_a, dp_b, dw, -q_a1 - q_b1 - q_m, q_m - q_a2 - q_b2, ds)

    def initial_state(self, params):
        return jnp.concatenate([Compressible().initial_state(params), jnp.zeros(4)])

    def state_scale(self, params):
        return jnp.concatenate([Compressible().state_scale(params), jnp.ones(4)])

    def observables(self, t, y, params, excitation):
        base, s = self._split(y, params)
        out = Compressible().observables(t, base, params, excitation)
        out["valve_opening"] = s
        out["valves_open"] = s > 0.0
        return out


class Incompressible(AbstractModel):
    """Incompressible oil (Falcao 2007), a switched stick-slip model. State: X, V, z, omega_m, Q_HP, Q_LP.

    With rigid oil the chamber pressures are algebraic. Moving up (V > 0) chamber A delivers
    A_p V to HP through valve A1 and B sucks alpha A_p V from LP through B2, so
    P_A = P_HP + dp(A_p V), P_B = P_LP - dp(alpha A_p V) with dp the valves' pressure drop;
    moving down, B delivers alpha A_p |V| to HP and A sucks A_p |V| from LP. The PTO-plus-seal
    resistance of each direction at speed |V| is R_up(|V|) and R_down(|V|); at V = 0 it can be
    anything in [R_down(0), R_up(0)], with R_up(0) = A_p (P_HP - alpha P_LP) + F_c0 + F_s0 and
    R_down(0) = A_p (P_LP - alpha P_HP) - F_c0 - F_s0: the buoy is *blocked* while the rest of
    the force F = F_exc - C z - S X lies in that range.

    The exact switched model: while V != 0 the buoy slides with the resistance of the direction
    V has; at V = 0 it sticks while F is in the range and leaves in the direction F pushes it
    otherwise. Here the slide is exactly that, everywhere (also inside the band below). Only
    sticking is regularised (Karnopp 1985), since a solver never lands on V = 0: inside the band
    |V| < ``stick_velocity`` with F between the threshold V is heading for at its speed and the
    static one beyond zero (F <= R_up(V) for V > 0, F >= R_down(|V|) for V < 0) the buoy is
    *stuck*: it decelerates at its exact rate, but no faster than |V| / ``stick_time`` (an
    exponential approach to V = 0 that never overshoots it), so each stop ends within a few
    ``stick_time`` of the exact one, with X differing from the exact stop by less than
    stick_velocity * stick_time (1e-6 m at the defaults; tested against an event-driven exact
    solution). During stick,
    reported pressures split the force linearly between the two valve limits (P_A from P_LP to
    P_HP, P_B from P_HP to P_LP); they do not enter the dynamics. Tests show the model is the
    beta -> infinity limit of :class:`Compressible`.

    Derivatives: the right-hand side jumps where the buoy sticks and where it is released, and
    autodiff of the discrete solution (forward or reverse mode, fused or diffrax) does not see
    how those switching times move with the parameters. Its parameter derivatives are biased:
    d(ring-wear integral)/d(generator damping) over 2 x 50 s came out 1.21x the converged
    central difference by both routes (the compressible model's: 0.998x). Use finite
    differences for this model's sensitivities.
    """

    name: ClassVar[str] = "incompressible"
    stick_velocity: float = 1e-3
    stick_time: float = 1e-3
    rest_velocity: float = 1e-9

    def state_names(self, params):
        n = _radiation_states(params)
        return ("X", "V", *(f"z{i + 1}" for i in range(n)), "omega_m", "Q_HP", "Q_LP")

    def _unpack(self, y, params):
        n = _radiation_states(params)
        return y[0], y[1], y[2 : 2 + n], y[2 + n], y[3 + n], y[4 + n]

    def _pressures(self, direction, speed, p_hp, p_lp, params):
        """(P_A, P_B) when moving with ``speed`` >= 0 in ``direction`` (+1 up, -1 down)."""
        cyl, valve, oil = params.cylinder, params.valve, params.oil
        ap, alpha = cyl.piston_area, cyl.area_ratio
        drop_a = pto.valve_pressure_drop(ap * speed, valve, oil)
        drop_b = pto.valve_pressure_drop(alpha * ap * speed, valve, oil)
        up = direction > 0
        p_a = jnp.where(up, p_hp + drop_a, p_lp - drop_a)
        p_b = jnp.where(up, p_lp - drop_b, p_hp + drop_b)
        return p_a, p_b

    def _resistance(self, direction, speed, p_hp, p_lp, params):
        """The PTO-plus-seal force [N] (positive down) sliding in ``direction`` (+1 up, -1 down)
        at ``speed`` = |V| >= 0: F_m at the valve-loaded pressures plus Stribeck friction."""
        fr = params.friction
        p_a, p_b = self._pressures(direction, speed, p_hp, p_lp, params)
        seal = fr.viscous * direction * speed + direction * (fr.coulomb + fr.stribeck * jnp.exp(-speed / fr.stribeck_velocity))
        return pto.pto_force(p_a, p_b, params.cylinder) + seal

    def _state(self, t, y, params, excitation):
        x, v, z, w_m, q_hp, q_lp = self._unpack(y, params)
        p_hp = pto.accumulator_pressure(q_hp, params.hp)
        p_lp = pto.accumulator_pressure(q_lp, params.lp)
        drive, dz = _hydro_forces(t, x, v, z, params, excitation)
        speed = jnp.abs(v)
        zero = jnp.zeros_like(speed)
        r_up0, r_down0 = self._resistance(1.0, zero, p_hp, p_lp, params), self._resistance(-1.0, zero, p_hp, p_lp, params)
        r_up, r_down = self._resistance(1.0, speed, p_hp, p_lp, params), self._resistance(-1.0, speed, p_hp, p_lp, params)
        # Stick: inside the band, F between the threshold of the direction V has (at its speed)
        # and the static threshold beyond V = 0, where the exact model would stop and stay.
        hi = jnp.where(v > 0, r_up, r_up0)
        lo = jnp.where(v < 0, r_down, r_down0)
        stuck = (speed < self.stick_velocity) & (drive >= lo) & (drive <= hi)
        # Slide in the direction V has; from rest (|V| <= rest_velocity), the way the force pushes.
        rest = self.rest_velocity
        direction = jnp.where(v > rest, 1.0, jnp.where(v < -rest, -1.0, jnp.where(drive > r_up0, 1.0, -1.0)))
        p_a, p_b = self._pressures(direction, speed, p_hp, p_lp, params)
        theta = jnp.clip((drive - r_down0) / (r_up0 - r_down0), 0.0, 1.0)
        p_a = jnp.where(stuck, p_lp + theta * (p_hp - p_lp), p_a)
        p_b = jnp.where(stuck, p_hp - theta * (p_hp - p_lp), p_b)
        resistance = jnp.where(direction > 0, r_up, r_down)
        return dict(x=x, v=v, w_m=w_m, q_hp=q_hp, q_lp=q_lp, p_hp=p_hp, p_lp=p_lp, drive=drive, dz=dz, stuck=stuck, resistance=resistance, p_a=p_a, p_b=p_b)

    def rhs(self, t, y, args):
        params, excitation = args
        s = self._state(t, y, params, excitation)
        cyl, body = params.cylinder, params.body
        v = s["v"]
        slide = (s["drive"] - s["resistance"] - pto.end_stop_force(s["x"], v, params.end_stop)) / (body.mass + body.added_mass_inf)
        # Stuck: the exact deceleration, but at most |V| / stick_time (never past V = 0).
        bound = -v / self.stick_time
        dv = jnp.where(s["stuck"], jnp.clip(slide, jnp.minimum(bound, 0.0), jnp.maximum(bound, 0.0)), slide)
        ap, alpha = cyl.piston_area, cyl.area_ratio
        v_up, v_down = jnp.maximum(v, 0.0), jnp.maximum(-v, 0.0)
        q_to_hp = ap * v_up + alpha * ap * v_down
        q_from_lp = alpha * ap * v_up + ap * v_down
        q_m = pto.motor_flow(s["w_m"], params.motor)
        dw = pto.motor_acceleration(s["w_m"], s["p_hp"], s["p_lp"], params.motor)
        return assemble(v, dv, s["dz"], dw, q_to_hp - q_m, q_m - q_from_lp)

    def initial_state(self, params):
        n = _radiation_states(params)
        q_hp = pto.accumulator_volume_at(params.hp.initial_pressure, params.hp)
        q_lp = pto.accumulator_volume_at(params.lp.initial_pressure, params.lp)
        return jnp.concatenate([jnp.zeros(2 + n), jnp.stack([_steady_motor_speed(params), q_hp, q_lp])])

    def state_scale(self, params):
        n = _radiation_states(params)
        return jnp.concatenate([jnp.ones(2 + n), jnp.array([100.0, 1e-3, 1e-3])])

    def observables(self, t, y, params, excitation):
        s = self._state(t, y, params, excitation)
        va, vb = pto.chamber_volumes(s["x"], params.cylinder)
        return {
            "P_A": s["p_a"],
            "P_B": s["p_b"],
            "P_HP": s["p_hp"],
            "P_LP": s["p_lp"],
            "F_exc": excitation(t),
            "F_m": pto.pto_force(s["p_a"], s["p_b"], params.cylinder),
            "oil_volume": va + vb + s["q_hp"] + s["q_lp"],
            "generator_power": params.motor.generator_damping * s["w_m"] ** 2,
            "omega_m": s["w_m"],
            "stuck": s["stuck"],
        }


class LinearDamper(AbstractModel):
    """Buoy with a linear PTO, F_pto = damping V + stiffness X. State: X, V, z.

    Its steady response to a regular wave is known in closed form from A(omega), B(omega),
    F_exc(omega): |X| = |F| / |S + stiffness - omega^2 (m + A(omega)) + i omega (B(omega) + damping)|.
    """

    name: ClassVar[str] = "linear"
    damping: float = 2e5
    stiffness: float = 0.0

    def state_names(self, params):
        return ("X", "V", *(f"z{i + 1}" for i in range(_radiation_states(params))))

    def rhs(self, t, y, args):
        params, excitation = args
        n = _radiation_states(params)
        x, v, z = y[0], y[1], y[2 : 2 + n]
        hydro, dz = _hydro_forces(t, x, v, z, params, excitation)
        body = params.body
        dv = (hydro - self.damping * v - self.stiffness * x) / (body.mass + body.added_mass_inf)
        return assemble(v, dv, dz)

    def initial_state(self, params):
        return jnp.zeros(2 + _radiation_states(params))

    def state_scale(self, params):
        return jnp.ones(2 + _radiation_states(params))

    def observables(self, t, y, params, excitation):
        return {"F_exc": excitation(t), "F_pto": self.damping * y[1] + self.stiffness * y[0]}
