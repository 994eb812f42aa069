"""The finite-element model: linear elasticity on P1 tetrahedra, K(E) u = F, or finite strain.

- element: vectorized element kernels (shape gradients, 3x3 stiffness blocks, strains, the
  Jacobian of the deformation);
- stiffness: K(E) = sum_r E_r K_r as a PETSc Mat, assembled in parallel per element, cheap
  to update for a new E, with products by dK/dE_r = K_r;
- solver: one PETSc KSP for the forward, adjoint and sensitivity solves (a Cholesky factor
  or CG + GAMG), and the rule that decides when a factor is rebuilt; the tangent's solver;
- boundary: fixed nodes, prescribed displacements, pressure and body-force loads, nodal
  forces (rank 0, file order);
- forward: ModelSettings, ForwardModel (a distributed mesh, K, the solver and the
  conversions between nodal arrays and dof Vecs);
- neohookean: the neo-Hookean material's stress and tangent per element;
- hyperelastic: HyperelasticModel, the forward model of that material (Newton, continuation);
- model: ElasticModel, the interface of a model that taoreg.inverse uses (a Protocol both
  models conform to), and make_model, which chooses one by ModelSettings.material;
- simulation: simulate() (one forward solve, optionally with prescribed displacements) and
  its Simulation.
"""
