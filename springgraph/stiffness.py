"""Tip stiffness ``K6`` of physical springs: a clamped cantilever beam and a coil spring.

``K6`` (6x6, SPD) is in ``[rot; trans]`` order about the unloaded tip, in the
spring's root frame (axis +z); units N m/rad, N/rad, N/m. The rig YAML's
``spring`` block (:func:`springgraph.rig.rig_from_dict`) builds its ``K6`` here.
"""

from __future__ import annotations

import numpy as np

__all__ = ["beam_stiffness", "coil_stiffness"]


def beam_stiffness(length: float, EI_x: float, EI_y: float, axial: float, torsion: float) -> np.ndarray:
    """Tip stiffness K6 of a clamped cantilever, ``[rot; trans]`` order, about the unloaded tip.

    The beam runs along +z from its clamp to its tip; the deflection reference
    (``root`` frame) is the unloaded tip, so the clamp sits at ``[0, 0, -L]``
    of the root frame and ``e0 = 0``. Euler-Bernoulli tip stiffness for tip
    rotation ``th`` [rad] and displacement ``u`` [m] (root axes)::

        F_x = 12 EI_y/L^3 u_x - 6 EI_y/L^2 th_y      M_y = -6 EI_y/L^2 u_x + 4 EI_y/L th_y
        F_y = 12 EI_x/L^3 u_y + 6 EI_x/L^2 th_x      M_x =  6 EI_x/L^2 u_y + 4 EI_x/L th_x
        F_z = axial u_z                               M_z = torsion th_z

    To first order ``e = Log(T_root_tip) = [th; u]``, so ``K6`` is this matrix
    (translation-tilt coupling ``6 EI / L^2``). Units: L m, EI N m^2, axial N/m,
    torsion N m/rad; K6 blocks N m/rad, N/rad, N/m.
    """
    L = float(length)
    K = np.zeros((6, 6))
    K[0, 0] = 4 * EI_x / L
    K[4, 4] = 12 * EI_x / L**3
    K[0, 4] = K[4, 0] = 6 * EI_x / L**2
    K[1, 1] = 4 * EI_y / L
    K[3, 3] = 12 * EI_y / L**3
    K[1, 3] = K[3, 1] = -6 * EI_y / L**2
    K[2, 2] = torsion
    K[5, 5] = axial
    return K


def coil_stiffness(shear, bending, axial: float, torsion: float, coupling: float) -> np.ndarray:
    """Tip stiffness K6 of a coil spring in bending, ``[rot; trans]`` order, about the unloaded tip.

    A coil spring is a beam whose shear compliance is not negligible (Timoshenko
    beam with a large shear parameter), so its lateral tip stiffness, tip tilt
    stiffness and their coupling are set independently rather than by one
    ``EI / L^n`` family. Parameters (axes of the root frame, spring axis +z):

    - ``shear`` [k_x, k_y] N/m: lateral tip stiffness along x, y with the tip tilt held
      (the diagonal ``K6[3, 3], K6[4, 4]``); a scalar means both.
    - ``bending`` [k_thx, k_thy] N m/rad: tilt stiffness about x, y with the tip position
      held (``K6[0, 0], K6[1, 1]``); a scalar means both.
    - ``axial`` N/m (``K6[5, 5]``), ``torsion`` N m/rad (``K6[2, 2]``).
    - ``coupling`` c (dimensionless, ``|c| < 1``): translation-tilt coupling as a fraction
      of ``sqrt(k_th k)``, with the cantilever's sign (c > 0: a tip pushed along +x tilts
      about +y, as a bent beam does)::

          K6[0, 4] = +c sqrt(k_thx k_y)      K6[1, 3] = -c sqrt(k_thy k_x)

      A clamped Euler-Bernoulli beam has ``c = sqrt(3)/2``; a Timoshenko beam
      ``sqrt(3 / (4 + phi))`` with shear parameter ``phi = 12 EI / (G A_s L^2)``, small for a coil.

    The potential ``U = 1/2 e^T K6 e`` is positive definite for ``|c| < 1`` (each 2x2
    tilt-translation block has determinant ``(1 - c^2) k_th k``).
    """
    kx, ky = (float(v) for v in np.broadcast_to(np.asarray(shear, float), (2,)))
    bx, by = (float(v) for v in np.broadcast_to(np.asarray(bending, float), (2,)))
    c = float(coupling)
    K = np.zeros((6, 6))
    K[0, 0], K[1, 1], K[2, 2] = bx, by, float(torsion)
    K[3, 3], K[4, 4], K[5, 5] = kx, ky, float(axial)
    K[0, 4] = K[4, 0] = c * np.sqrt(bx * ky)
    K[1, 3] = K[3, 1] = -c * np.sqrt(by * kx)
    return K
