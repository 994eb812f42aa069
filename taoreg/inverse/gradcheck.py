"""Gradient checks of an objective: a Taylor test that returns its rates, and finite differences."""
import numpy as np


def taylor_test(problem, x, dx, eps0=1e-2, steps=6):
    """Remainders |Phi(x + e dx) - Phi(x) - e g.dx| for e = eps0 / 2^k, and their decay rates.

    A correct gradient gives rates near 2 (the remainder is second order); a wrong one near 1.
    """
    g = x.duplicate()
    phi0 = problem.objective_gradient(x, g)
    slope = g.dot(dx)
    eps = eps0 / 2.0 ** np.arange(steps)
    rem = []
    xe = x.duplicate()
    for e in eps:
        x.copy(xe)
        xe.axpy(e, dx)
        rem.append(abs(problem.objective(xe) - phi0 - e * slope))
    rem = np.array(rem)
    rates = np.log2(rem[:-1] / rem[1:])
    xe.destroy()
    g.destroy()
    return eps, rem, rates


def finite_difference(problem, x, dx, eps=1e-6):
    """Central difference of Phi along dx, and the gradient's directional derivative."""
    g = x.duplicate()
    problem.objective_gradient(x, g)
    slope = g.dot(dx)
    xe = x.duplicate()
    x.copy(xe)
    xe.axpy(eps, dx)
    plus = problem.objective(xe)
    x.copy(xe)
    xe.axpy(-eps, dx)
    minus = problem.objective(xe)
    xe.destroy()
    g.destroy()
    return (plus - minus) / (2 * eps), slope
