"""4-vector and 4 x 4 closed forms on lists of Python floats, for the control loop.

On these sizes numpy's per-call overhead (2-4 µs here) dominates the arithmetic; the partition
and the visibility thresholds do their small products with these. Vectors are 4-lists,
operators row-major flattened 16-lists.
"""


def dot(x, y) -> float:
    """x . y of two 4-lists."""
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2] + x[3] * y[3]


def mat_vec(H, x) -> list:
    """H x for a flat (16,) row-major list H and a 4-list x."""
    x0, x1, x2, x3 = x
    return [H[i] * x0 + H[i + 1] * x1 + H[i + 2] * x2 + H[i + 3] * x3 for i in (0, 4, 8, 12)]


def vec_mat(x, H) -> list:
    """x^T H for a 4-list x and a flat (16,) row-major list H."""
    x0, x1, x2, x3 = x
    h0, h1, h2, h3, h4, h5, h6, h7, h8, h9, h10, h11, h12, h13, h14, h15 = H
    return [
        x0 * h0 + x1 * h4 + x2 * h8 + x3 * h12,
        x0 * h1 + x1 * h5 + x2 * h9 + x3 * h13,
        x0 * h2 + x1 * h6 + x2 * h10 + x3 * h14,
        x0 * h3 + x1 * h7 + x2 * h11 + x3 * h15,
    ]
