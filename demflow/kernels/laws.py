"""Contact laws as plain scalar functions, written once for every backend.

Nothing here imports numba: :mod:`demflow.kernels.jitable` registers these functions so that the
CPU kernels (``numba.njit``) and the GPU kernels (``numba.cuda.jit``) call the same source.
Every function takes and returns scalars (tuples for vectors); units are SI.

Conventions. A pair is always evaluated in its canonical orientation: particle ``a`` has the
lower global id, ``n`` is the unit vector from ``a`` to ``b``, the overlap is
``delta = R_a + R_b - |x_b - x_a|`` and ``u`` is the velocity of ``a`` relative to ``b`` at the
contact point. A wall is the partner ``b`` with infinite radius and mass.

References
----------
* Hertz normal stiffness and the restitution damping of LIGGGHTS' ``gran model hertz``:
  Tsuji, Tanaka and Ishida, Powder Technol. 71 (1992) 239; Antypov and Elliott, EPL 94 (2011)
  50004 (the sqrt(5/6) factor that makes the produced restitution equal the input);
  LIGGGHTS-PUBLIC ``normal_model_hertz.h``.
* Mindlin tangential stiffness kt = 8 G* sqrt(R* delta): Mindlin, J. Appl. Mech. 16 (1949) 259;
  Di Renzo and Di Maio, Chem. Eng. Sci. 59 (2004) 525.
* Tangential history with Coulomb cap: Cundall and Strack, Geotechnique 29 (1979) 47;
  Luding, Granular Matter 10 (2008) 235 (projection of the spring onto the tangent plane).
* Constant directional torque rolling resistance: Zhou et al., Physica A 269 (1999) 536;
  Ai et al., Powder Technol. 206 (2011) 269 (model A).
"""

import math

LAW_HERTZ = 0
LAW_LINEAR = 1

SQRT_5_6 = math.sqrt(5.0 / 6.0)


def damping_beta(restitution):
    """beta = ln e / sqrt(ln^2 e + pi^2); zero for e = 1 (no dissipation)."""
    if restitution >= 1.0:
        return 0.0
    log_e = math.log(restitution)
    return log_e / math.sqrt(log_e * log_e + math.pi * math.pi)


def effective_modulus(e1, nu1, e2, nu2):
    """1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2 (Pa); E2 = inf gives a rigid partner."""
    inv = (1.0 - nu1 * nu1) / e1
    if e2 != math.inf:
        inv += (1.0 - nu2 * nu2) / e2
    return 1.0 / inv


def effective_shear_modulus(e1, nu1, e2, nu2):
    """1/G* = 2(2 - nu1)(1 + nu1)/E1 + 2(2 - nu2)(1 + nu2)/E2 (Pa), as LIGGGHTS."""
    inv = 2.0 * (2.0 - nu1) * (1.0 + nu1) / e1
    if e2 != math.inf:
        inv += 2.0 * (2.0 - nu2) * (1.0 + nu2) / e2
    return 1.0 / inv


def hertz_coefficients(e_star, g_star, r_star, m_star, delta, beta):
    """Hertz-Mindlin stiffnesses (N/m) and damping coefficients (kg/s) at overlap delta (m).

    kn = 4/3 E* sqrt(R* delta), kt = 8 G* sqrt(R* delta),
    gamma_n = -2 sqrt(5/6) beta sqrt(2 E* sqrt(R* delta) m*),
    gamma_t = -2 sqrt(5/6) beta sqrt(kt m*).
    """
    sqrt_rd = math.sqrt(r_star * delta)
    kn = 4.0 / 3.0 * e_star * sqrt_rd
    kt = 8.0 * g_star * sqrt_rd
    sn = 2.0 * e_star * sqrt_rd
    gamma_n = -2.0 * SQRT_5_6 * beta * math.sqrt(sn * m_star)
    gamma_t = -2.0 * SQRT_5_6 * beta * math.sqrt(kt * m_star)
    return kn, kt, gamma_n, gamma_t


def linear_coefficients(k_normal, k_tangential, m_star, beta, damp_n, damp_t):
    """Linear spring-dashpot: constant kn, kt (N/m); gamma = -2 beta sqrt(k m*) (kg/s) from
    the restitution, plus m* times the damping coefficients per unit effective mass
    ``damp_n``, ``damp_t`` (1/s) of LAMMPS' ``pair gran/hooke/history`` (gamma_n, gamma_t
    there). A scene gives one or the other; the unused one is 0 and adds nothing.

    With attraction allowed the restitution coefficient is exactly e
    (damped harmonic oscillator, e = exp(-pi zeta / sqrt(1 - zeta^2)), zeta = -beta); with
    damping coefficients, zeta = damp_n / (2 sqrt(kn / m*)).
    """
    gamma_n = m_star * damp_n
    gamma_t = m_star * damp_t
    if beta != 0.0:     # the restitution's dashpots (two square roots a contact)
        gamma_n = -2.0 * beta * math.sqrt(k_normal * m_star) + gamma_n
        gamma_t = -2.0 * beta * math.sqrt(k_tangential * m_star) + gamma_t
    return k_normal, k_tangential, gamma_n, gamma_t


def normal_force(kn, gamma_n, delta, approach_speed, clip):
    """Repulsive normal force magnitude Fn = kn delta + gamma_n dDelta/dt (N).

    ``approach_speed`` is d(delta)/dt. With ``clip`` the force is never attractive.
    """
    fn = kn * delta + gamma_n * approach_speed
    if clip and fn < 0.0:
        fn = 0.0
    return fn


def tangential_history(sx, sy, sz, ux, uy, uz, nx, ny, nz, dt, kt, gamma_t, friction, fn,
                       damping, update, cap_total):
    """Tangential force on ``a`` (N) and the updated spring xi (m), with a Coulomb cap.

    xi += u dt, projected onto the tangent plane. Two forms of the cap:

    * ``cap_total`` (default; LAMMPS ``pair granular``, Marshall, J. Comput. Phys. 228 (2009)
      1541): Ft = -kt xi - gamma_t u; if |Ft| > mu |Fn|, Ft = mu |Fn| Ft/|Ft| and the spring is
      set so that -kt xi - gamma_t u = Ft. Coulomb's law bounds the whole friction force.
    * elastic cap (LIGGGHTS ``tangential history``): Ft = -kt xi; if |Ft| > mu |Fn|,
      Ft = mu |Fn| Ft/|Ft| and xi = -Ft/kt (sliding); else Ft -= gamma_t u. The damping term
      is not capped, so at the onset of a fast slide |Ft| can exceed mu |Fn| for a few steps.

    ``damping`` False drops gamma_t. ``update`` is False when forces are re-evaluated without
    advancing time (the set-up force evaluation).
    """
    if update:
        sx += ux * dt
        sy += uy * dt
        sz += uz * dt
        s_n = sx * nx + sy * ny + sz * nz
        sx -= s_n * nx
        sy -= s_n * ny
        sz -= s_n * nz
    if not damping:
        gamma_t = 0.0
    cap = friction * abs(fn)
    # the trial force: spring and damping (total cap) or the spring alone (elastic cap)
    g_in_cap = gamma_t if cap_total else 0.0
    fx = -kt * sx - g_in_cap * ux
    fy = -kt * sy - g_in_cap * uy
    fz = -kt * sz - g_in_cap * uz
    # |F|^2 against cap^2: a sticking contact (most of a bed's) needs no square root
    f_sq = fx * fx + fy * fy + fz * fz
    if f_sq > cap * cap:
        if f_sq > 0.0:
            ratio = cap / math.sqrt(f_sq)
            fx *= ratio
            fy *= ratio
            fz *= ratio
            # sliding: the spring that gives the capped force
            inv_kt = 1.0 / kt
            sx = -(fx + g_in_cap * ux) * inv_kt
            sy = -(fy + g_in_cap * uy) * inv_kt
            sz = -(fz + g_in_cap * uz) * inv_kt
        else:
            fx = 0.0
            fy = 0.0
            fz = 0.0
    elif not cap_total:
        fx -= gamma_t * ux
        fy -= gamma_t * uy
        fz -= gamma_t * uz
    return fx, fy, fz, sx, sy, sz


def tangential_no_history(ux, uy, uz, gamma_t, friction, fn):
    """Viscous tangential force Ft = -gamma_t u, capped at mu |Fn| (N)."""
    fx = -gamma_t * ux
    fy = -gamma_t * uy
    fz = -gamma_t * uz
    f_sq = fx * fx + fy * fy + fz * fz
    cap = friction * abs(fn)
    if f_sq > cap * cap and f_sq > 0.0:
        ratio = cap / math.sqrt(f_sq)
        fx *= ratio
        fy *= ratio
        fz *= ratio
    return fx, fy, fz


def rolling_torque(wx, wy, wz, rolling_friction, r_star, fn):
    """Constant directional torque on ``a`` (N m): -mu_r R* |Fn| w/|w|, w = omega_a - omega_b."""
    w_mag = math.sqrt(wx * wx + wy * wy + wz * wz)
    if w_mag == 0.0:
        return 0.0, 0.0, 0.0
    scale = -rolling_friction * r_star * abs(fn) / w_mag
    return scale * wx, scale * wy, scale * wz


def contact(law, e_star, g_star, r_star, m_star, k_normal, k_tangential, beta, damp_n, damp_t,
            friction, rolling_friction, clip, damping, history, update, cap_total, dt,
            n, delta, lever_a, lever_b, v, wa, wb, spring):
    """One contact in canonical orientation: force on ``a``, torques on ``a`` and ``b``, spring.

    ``n`` is the unit normal (a tuple of 3), ``v`` is v_a - v_b (m/s); ``wa``, ``wb`` the
    angular velocities (rad/s); ``spring`` the tangential spring (m); ``lever_a`` and
    ``lever_b`` the distances from the centres to the contact point, R - delta/2 (m); for a
    wall ``lever_b`` is 0 and ``wb`` is zero. The torque on ``b`` follows from the force on
    ``b`` being -F_a applied at -lever_b n. Returns
    (fx, fy, fz, tax, tay, taz, tbx, tby, tbz, sx, sy, sz).

    Vectors travel as tuples so that a call has fewer than 30 arguments: Python compiles a
    longer call into one with ``*args``, which numba can neither inline nor pass without
    packing every value (the contact kernels ran ~20 % slower so).
    """
    nx, ny, nz = n
    vx, vy, vz = v
    wax, way, waz = wa
    wbx, wby, wbz = wb
    sx, sy, sz = spring
    if law == LAW_HERTZ:
        kn, kt, gamma_n, gamma_t = hertz_coefficients(e_star, g_star, r_star, m_star, delta, beta)
    else:
        kn, kt, gamma_n, gamma_t = linear_coefficients(k_normal, k_tangential, m_star, beta,
                                                       damp_n, damp_t)
    # velocity of a relative to b at the contact point: v + wa x (lever_a n) + wb x (lever_b n)
    cx = lever_a * wax + lever_b * wbx
    cy = lever_a * way + lever_b * wby
    cz = lever_a * waz + lever_b * wbz
    ux = vx + (cy * nz - cz * ny)
    uy = vy + (cz * nx - cx * nz)
    uz = vz + (cx * ny - cy * nx)
    approach = ux * nx + uy * ny + uz * nz
    fn = normal_force(kn, gamma_n, delta, approach, clip)
    ux -= approach * nx
    uy -= approach * ny
    uz -= approach * nz
    ftx = 0.0
    fty = 0.0
    ftz = 0.0
    if friction > 0.0:
        if history:
            ftx, fty, ftz, sx, sy, sz = tangential_history(
                sx, sy, sz, ux, uy, uz, nx, ny, nz, dt, kt, gamma_t, friction, fn, damping, update,
                cap_total)
        else:
            ftx, fty, ftz = tangential_no_history(ux, uy, uz, gamma_t, friction, fn)
    fx = ftx - fn * nx
    fy = fty - fn * ny
    fz = ftz - fn * nz
    # torque on a: (lever_a n) x Ft; on b: (-lever_b n) x (-Ft) = lever_b n x Ft
    qx = ny * ftz - nz * fty
    qy = nz * ftx - nx * ftz
    qz = nx * fty - ny * ftx
    tax = lever_a * qx
    tay = lever_a * qy
    taz = lever_a * qz
    tbx = lever_b * qx
    tby = lever_b * qy
    tbz = lever_b * qz
    if rolling_friction > 0.0:
        rx, ry, rz = rolling_torque(wax - wbx, way - wby, waz - wbz, rolling_friction, r_star, fn)
        tax += rx
        tay += ry
        taz += rz
        tbx -= rx
        tby -= ry
        tbz -= rz
    return fx, fy, fz, tax, tay, taz, tbx, tby, tbz, sx, sy, sz


def hertz_elastic_energy(e_star, r_star, delta):
    """Elastic energy stored in a Hertz contact, 8/15 E* sqrt(R*) delta^(5/2) (J)."""
    return 8.0 / 15.0 * e_star * math.sqrt(r_star) * delta ** 2.5
