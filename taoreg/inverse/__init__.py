"""The inverse problem: which E and F make the simulated organ surfaces land on the reference ones.

- surfaces: organ surface nodes of a mesh, reference surfaces (closed triangle surfaces);
- distance: signed distance maps of the reference surfaces with a smooth B-spline interpolant;
- misfit: Phi(u) = 1/2 sum_v w_v d(v + u_v)^2 per organ, and its derivative; DataMisfit
  adds the further data terms:
  - image: the reference intensities at the deformed moving voxels against the moving ones
    (ssd, lncc);
  - pairs: landmark pairs, |x + u(x) - y|^2;
  - interpolation: u at fixed material points as a PETSc Mat (P1), shared by both;
  - dataterms: which voxels and points they see, located once in the mesh, and DATA_TERMS;
- interfaces: the DataTerm and LoadModel Protocols, what each method returns;
- loads: the load models (nodal, pressure, traction) and LOAD_MODELS; walls: the loaded
  walls' matrices and modes on rank 0;
- parameters: the scaled optimization variables x = [E; F], bounds, index sets;
- problem: Phi(x) and its adjoint gradient (and the seed's Jacobian route), the
  Gauss-Newton Hessian in E;
- initial: the seed's initial forces (section 2.2);
- optimizer: TAO BLMVM in the seed's alternating phases (OptimizerSettings); phase: one
  phase's TAO solve and its Gauss-Newton start;
- gradcheck: Taylor tests and finite differences;
- roles, settings, state, result: which region plays which part, RegistrationSettings, the
  state a checkpoint holds, the Registration a run returns;
- register: register_mesh(), the library call; summary: the summary of its result and the
  uncertainty of E.
"""
