"""Derived physical parameters of a scene: material pair tables, contact options, time scales.

References: Rayleigh time T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766) (Li, Xu and Thornton,
Powder Technol. 160 (2005) 219); Hertz contact time t_c = 2.9432 delta_max / v with
delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5) (Johnson, Contact Mechanics, 1985, ch. 11).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config.schema import Scene
from .kernels import laws

# 2 * integral_0^1 (1 - s^(5/2))^(-1/2) ds = 0.8 B(2/5, 1/2)
HERTZ_TIME_FACTOR = 0.8 * math.gamma(0.4) * math.gamma(0.5) / math.gamma(0.9)


@dataclass(frozen=True)
class ContactTables:
    material_names: tuple[str, ...]
    density: np.ndarray         # (n_mat,) kg/m^3
    e_star: np.ndarray          # (n_mat, n_mat) Pa
    g_star: np.ndarray          # (n_mat, n_mat) Pa
    e_wall: np.ndarray          # (n_mat,) Pa, particle against wall
    g_wall: np.ndarray          # (n_mat,) Pa
    prm: np.ndarray             # float parameters, see kernels.cpu P_*
    opt: np.ndarray             # int options, see kernels.cpu O_*


def needs_history(scene: Scene) -> bool:
    return scene.contact.friction > 0.0 and scene.contact.tangential == "history"


def needs_rotation(scene: Scene) -> bool:
    """Torque can arise only from friction or rolling resistance."""
    return scene.contact.friction > 0.0 or scene.contact.rolling_friction > 0.0


def contact_tables(scene: Scene, dt: float) -> ContactTables:
    from .kernels import cpu

    names = tuple(scene.materials)
    mats = [scene.materials[k] for k in names]
    n = len(mats)
    e_star = np.empty((n, n))
    g_star = np.empty((n, n))
    for i, a in enumerate(mats):
        for j, b in enumerate(mats):
            e_star[i, j] = laws.effective_modulus(a.youngs_modulus, a.poisson_ratio,
                                                  b.youngs_modulus, b.poisson_ratio)
            g_star[i, j] = laws.effective_shear_modulus(a.youngs_modulus, a.poisson_ratio,
                                                        b.youngs_modulus, b.poisson_ratio)
    wall = scene.materials.get(scene.walls.material) if scene.walls.material else None
    e_w = wall.youngs_modulus if wall else math.inf
    nu_w = wall.poisson_ratio if wall else 0.0
    e_wall = np.array([laws.effective_modulus(a.youngs_modulus, a.poisson_ratio, e_w, nu_w)
                       for a in mats])
    g_wall = np.array([laws.effective_shear_modulus(a.youngs_modulus, a.poisson_ratio, e_w, nu_w)
                       for a in mats])
    c = scene.contact
    prm = np.zeros(8)
    if c.law == "linear":
        prm[cpu.P_KN] = c.stiffness.normal
        prm[cpu.P_KT] = c.stiffness.tangential or 2.0 / 7.0 * c.stiffness.normal
    if c.damping is not None:     # LAMMPS' gamma_n, gamma_t: restitution plays no part
        prm[cpu.P_DAMP_N] = c.damping.normal
        prm[cpu.P_DAMP_T] = (c.damping.tangential if c.damping.tangential is not None
                             else 0.5 * c.damping.normal)
    else:
        prm[cpu.P_BETA] = laws.damping_beta(c.restitution)
    prm[cpu.P_MU] = c.friction
    prm[cpu.P_MUR] = c.rolling_friction
    prm[cpu.P_DT] = dt
    opt = np.zeros(6, dtype=np.int64)
    opt[cpu.O_LAW] = laws.LAW_HERTZ if c.law == "hertz_mindlin" else laws.LAW_LINEAR
    opt[cpu.O_CLIP] = int(c.clip_attraction)
    opt[cpu.O_DAMP] = int(c.tangential_damping)
    opt[cpu.O_HISTORY] = int(needs_history(scene))
    opt[cpu.O_UPDATE] = 1
    opt[cpu.O_CAP_TOTAL] = int(c.coulomb_cap == "total")
    density = np.array([m.density for m in mats])
    return ContactTables(names, density, e_star, g_star, e_wall, g_wall, prm, opt)


def smallest_rayleigh_time(scene, material: np.ndarray, radius: np.ndarray) -> float:
    """The smallest Rayleigh time (s) of particles with these material indices and radii:
    each material's smallest particle; infinity for no particle."""
    best = math.inf
    for k, name in enumerate(scene.materials):
        sel = material == k
        if sel.any():
            m = scene.materials[name]
            best = min(best, rayleigh_time(float(radius[sel].min()), m.density,
                                           m.youngs_modulus, m.poisson_ratio))
    return best


def rayleigh_time(radius: float, density: float, youngs: float, poisson: float) -> float:
    """T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766), G = E / (2 (1 + nu)) (s)."""
    g = youngs / (2.0 * (1.0 + poisson))
    return math.pi * radius * math.sqrt(density / g) / (0.1631 * poisson + 0.8766)


def hertz_max_overlap(e_star: float, r_star: float, m_star: float, speed: float) -> float:
    """delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5) for an elastic impact at speed v (m)."""
    return (15.0 * m_star * speed ** 2 / (16.0 * e_star * math.sqrt(r_star))) ** 0.4


def hertz_contact_time(e_star: float, r_star: float, m_star: float, speed: float) -> float:
    """t_c = 2.9432 delta_max / v (s), the duration of an elastic Hertz impact."""
    return HERTZ_TIME_FACTOR * hertz_max_overlap(e_star, r_star, m_star, speed) / speed


def hertz_max_force(e_star: float, r_star: float, delta_max: float) -> float:
    """F_max = 4/3 E* sqrt(R*) delta_max^(3/2) (N)."""
    return 4.0 / 3.0 * e_star * math.sqrt(r_star) * delta_max ** 1.5
