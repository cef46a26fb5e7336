"""Contact-network probes: rigidity and stiffness matrices of the pinned contact network,
elastic moduli, estimates (Voigt, Reuss) and the fluctuation model of [LaRagione2024].

Sign conventions ([Roux-lectures-1], [Roux-review]): strains and stresses are positive in
compression; the relative displacement at contact (i, j) is the *approach* of i towards j,
dU_ij = u_i - u_j + (R_i theta_i + R_j theta_j) x n_ij, and the force f_ij is the one exerted
by i on j, so that df_ij = K_ij dU_ij with positive normal stiffness.

Lever arms: the rigidity and stiffness matrices use the radii R (as [Roux-lectures-1]/[Roux-review]
do); the engine uses R - h/2 (openmm_gran.contact.numpy_law.lever_arms), an O(h/R) ~ 1e-4
difference.

Dimensions: every probe reads ``network.dimension``: 3 (spheres, 6 DOFs per grain, C 6x6)
or 2 (disks in the plane z = 0, 3 DOFs per disk, one tangential row t = e_z x n per contact,
C 3x3 over (11, 22, 12) in N/m); docs/PROBES.md.

Modules: network (contacts, rattlers via openmm_gran.analysis.measures, pinning), rigidity (G, dense
ranks), indeterminacy (sparse k, h, g_a vs z*; CLI), stiffness (K(1), K(2), elastoplastic
contact stiffness), solvers (AMG-PCG, grain aggregates and rigid-body modes), moduli (C by
static condensation; CLI), modes (eigenmodes, DOS, participation, stability; CLI),
stress_probes (static elastoplastic directional probes; CLI), quasi_elastic (engine strain
increments vs C; CLI), estimates (Voigt/Reuss), fluctuation ([LaRagione2024]; CLI), lattices (test
states, tiling).
"""

from __future__ import annotations
