"""The finite-element model: linear elasticity on P1 tetrahedra, K(E) u = F.

- element: vectorized element kernels (shape gradients, 3x3 stiffness blocks, strains, the
  Jacobian of the deformation);
- stiffness: K(E) = sum_r E_r K_r as a PETSc Mat, assembled in parallel per element, cheap
  to update for a new E, with products by dK/dE_r = K_r;
- solver: one PETSc KSP for the forward, adjoint and sensitivity solves (a Cholesky factor
  or CG + GAMG), and the rule that decides when a factor is rebuilt;
- boundary: fixed nodes, pressure loads, nodal forces (rank 0, file order);
- forward: ModelSettings, ForwardModel (a distributed mesh, K, the solver and the
  conversions between nodal arrays and dof Vecs), and simulate() (one forward solve).
"""
