"""Paper Fig. S1: Euler's approximations of the ellipse perimeter against the exact value.

Semi-axes a = 1 and b in [0, 1], plotted against 1 - b. All three perimeters are the functions the
energy densities use (epimech.physics.energy: perimeter_isotropic = zero order, perimeter_euler2 = second
order, perimeter_exact = AGM), evaluated at M = diag(a^2, b^2). The exact value is cross-checked
against 4 a E(1 - b^2/a^2) (scipy). At b = 0 exactly M is singular and the AGM form is undefined,
so the first point is evaluated at b = 1e-9 (where the exact perimeter is 4a to 1e-15).

    python demos/figS1_euler_perimeter.py [--out DIR] [--quick]
"""

from __future__ import annotations

import math

import matplotlib
import numpy as np

from epimech import _dolfinx  # noqa: F401

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import scipy.special

from epimech.discretisation.pointwise import PointwiseExpression
from epimech.gallery.figures import demo_arguments, save_png
from epimech.physics.energy import perimeter_euler2, perimeter_exact, perimeter_isotropic
from epimech.run.output.writers import write_json

import ufl
from mpi4py import MPI

B_MIN = 1e-9


def perimeters() -> PointwiseExpression:
    def build(x):
        M = ufl.as_matrix([[x["a"] ** 2, 0.0], [0.0, x["b"] ** 2]])
        return ufl.as_vector([perimeter_isotropic(M), perimeter_euler2(M), perimeter_exact(M)])

    return PointwiseExpression(build, {"a": (), "b": ()})


def main() -> None:
    args = demo_arguments(__doc__.splitlines()[0])
    a = 1.0
    b = np.linspace(0.0, 1.0, 51 if args.quick else 401)
    b_eval = np.maximum(b, B_MIN)
    L = perimeters().map(a=np.full_like(b, a), b=b_eval)
    L0, L2, Lx = L[:, 0], L[:, 1], L[:, 2]
    reference = 4.0 * a * scipy.special.ellipe(1.0 - (b_eval / a) ** 2)
    data = {
        "figure": "S1",
        "description": "ellipse perimeter L(a=1, b): Euler zero order pi sqrt(2(a^2+b^2)), second order "
        "pi sqrt(2(a^2+b^2)) (1 - h^2/16), h = (a^2-b^2)/(a^2+b^2), exact (AGM); vs 1 - b",
        "a": a,
        "b_min_evaluated": B_MIN,
        "b": b,
        "one_minus_b": 1.0 - b,
        "L_exact": Lx,
        "L_euler0": L0,
        "L_euler2": L2,
        "rel_error_euler0": L0 / Lx - 1.0,
        "rel_error_euler2": L2 / Lx - 1.0,
        "max_abs_dev_exact_vs_scipy_ellipe": float(np.max(np.abs(Lx - reference))),
        "at_b0": {
            "L_exact": float(Lx[0]),
            "L_euler0": float(L0[0]),
            "L_euler2": float(L2[0]),
            "closed_forms": {
                "exact": 4 * a,
                "euler0": math.pi * math.sqrt(2) * a,
                "euler2": 15 * math.pi * math.sqrt(2) * a / 16,
            },
        },
    }
    write_json(args.out / "figS1.json", data, MPI.COMM_SELF)

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(4.6, 5.2), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    x = 1.0 - b
    ax.plot(x, Lx, "k-", lw=2.2, label="exact")
    ax.plot(x, L0, "C0--", label="Euler, zero order (Eq. 4)")
    ax.plot(x, L2, "C3-.", label="Euler, second order")
    ax.set_ylabel("perimeter $L$")
    ax.set_title("Fig. S1: ellipse perimeter, $a = 1$", fontsize=10)
    ax.legend(fontsize=8)
    ax2.plot(x, 100 * (L0 / Lx - 1), "C0--")
    ax2.plot(x, 100 * (L2 / Lx - 1), "C3-.")
    ax2.axhline(0.0, color="k", lw=0.6)
    ax2.set_ylabel("error (%)")
    ax2.set_xlabel("$1 - b$")
    ax2.set_xlim(0, 1)
    fig.tight_layout()
    save_png(fig, args.out / "figS1.png")
    print(
        f"figS1: L(b=0) exact {Lx[0]:.6f}, Euler0 {L0[0]:.6f} ({100 * (L0[0] / Lx[0] - 1):+.2f} %), "
        f"Euler2 {L2[0]:.6f} ({100 * (L2[0] / Lx[0] - 1):+.2f} %); |AGM - ellipe| <= "
        f"{data['max_abs_dev_exact_vs_scipy_ellipe']:.1e}"
    )


if __name__ == "__main__":
    main()
