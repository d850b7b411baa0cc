"""Rotations and rigid transforms in double precision.

mathutils computes in single precision; the poses sent to the service and
the channels baked from its answer are converted here in Python floats, so
that the only rounding to single precision is Blender's own storage.

A rotation is a 3x3 matrix as a tuple of rows; a quaternion is (w, x, y, z);
a pose is (R, t), mapping a body point x to R x + t. Euler angles follow
Blender's rotation modes: mode "XYZ" rotates about X first, then Y, then Z,
so its matrix is Rz @ Ry @ Rx, and the angles are stored as (x, y, z)
whatever the order.
"""

import math

IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def matmul(a, b):
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3))


def transpose(a):
    return tuple(tuple(a[j][i] for j in range(3)) for i in range(3))


def apply(a, v):
    return tuple(sum(a[i][k] * v[k] for k in range(3)) for i in range(3))


def compose(first, second):
    """The pose `first` after `second`: x -> R1 (R2 x + t2) + t1."""
    (r1, t1), (r2, t2) = first, second
    return matmul(r1, r2), tuple(a + b for a, b in zip(apply(r1, t2), t1))


def invert(pose):
    r, t = pose
    rt = transpose(r)
    return rt, tuple(-c for c in apply(rt, t))


def affine_inverse(m):
    """The inverse of a general affine 4x4 matrix (rows), in doubles: the
    parent part of a Blender world matrix may scale, so no transpose here."""
    a = [row[:3] for row in m[:3]]
    cof = [
        [
            a[(i + 1) % 3][(j + 1) % 3] * a[(i + 2) % 3][(j + 2) % 3]
            - a[(i + 1) % 3][(j + 2) % 3] * a[(i + 2) % 3][(j + 1) % 3]
            for j in range(3)
        ]
        for i in range(3)
    ]
    det = sum(a[0][j] * cof[0][j] for j in range(3))
    if det == 0.0:
        raise ValueError("a singular matrix")
    inv = tuple(tuple(cof[j][i] / det for j in range(3)) for i in range(3))
    t = apply(inv, [m[i][3] for i in range(3)])
    return [list(inv[i]) + [-t[i]] for i in range(3)] + [[0.0, 0.0, 0.0, 1.0]]


def affine_mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def rows(matrix):
    """A mathutils matrix (or nested sequence) as lists of Python floats."""
    return [[float(c) for c in row] for row in matrix]


def pose_of_affine(m):
    """The pose of an affine matrix whose 3x3 part is a rotation."""
    return tuple(tuple(m[i][:3]) for i in range(3)), tuple(m[i][3] for i in range(3))


def affine_of_pose(pose):
    r, t = pose
    return [list(r[i]) + [t[i]] for i in range(3)] + [[0.0, 0.0, 0.0, 1.0]]


def rigidity_error(m3):
    """How far a 3x3 matrix is from a rotation: the largest entry of
    M^T M - I, or 2 for a reflection."""
    if det(m3) <= 0.0:
        return 2.0
    g = matmul(transpose(m3), m3)
    return max(abs(g[i][j] - (1.0 if i == j else 0.0)) for i in range(3) for j in range(3))


def det(a):
    return (
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    )


# ---------------------------------------------------------------- quaternions


def normalized(q):
    n = math.sqrt(sum(c * c for c in q))
    if n == 0.0:
        raise ValueError("a zero quaternion")
    return tuple(c / n for c in q)


def quaternion_to_matrix(q):
    # Blender reads a zero quaternion as (0, 1, 0, 0), half a turn about x
    # (its normalize_qt), and so does this.
    w, x, y, z = normalized(q) if any(q) else (0.0, 1.0, 0.0, 0.0)
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def matrix_to_quaternion(r):
    """Shepperd's method: the largest of the four diagonal combinations
    carries the division, so no branch loses precision; w >= 0 when w is
    the largest."""
    trace = r[0][0] + r[1][1] + r[2][2]
    diagonal = [trace, r[0][0], r[1][1], r[2][2]]
    largest = max(range(4), key=lambda i: diagonal[i] if i == 0 else 2 * diagonal[i] - trace)
    if largest == 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (s / 4, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s)
    elif largest == 1:
        s = 2.0 * math.sqrt(1.0 + r[0][0] - r[1][1] - r[2][2])
        q = ((r[2][1] - r[1][2]) / s, s / 4, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s)
    elif largest == 2:
        s = 2.0 * math.sqrt(1.0 + r[1][1] - r[0][0] - r[2][2])
        q = ((r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, s / 4, (r[1][2] + r[2][1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r[2][2] - r[0][0] - r[1][1])
        q = ((r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, s / 4)
    return normalized(q)


def dot(a, b):
    return sum(x * y for x, y in zip(a, b))


def same_hemisphere(q, reference):
    """q or -q, whichever is nearer `reference` (the same rotation)."""
    return q if dot(q, reference) >= 0.0 else tuple(-c for c in q)


# ---------------------------------------------------------------- Euler angles


def _axis_rotation(axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    if axis == 0:
        return ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))
    if axis == 1:
        return ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def _axes(order):
    return ["XYZ".index(a) for a in order]


def euler_to_matrix(angles, order):
    result = IDENTITY
    for axis in _axes(order):
        result = matmul(_axis_rotation(axis, angles[axis]), result)
    return result


def matrix_to_euler(r, order, near=None):
    """Euler angles (x, y, z) of rotation mode `order` for the rotation r;
    with `near`, the equivalent angles closest to it (each angle moved by
    whole turns, and the other branch of the decomposition tried), so that
    baked curves do not jump by 2 pi."""
    i, j, k = _axes(order)
    # R = R_k(c) R_j(b) R_i(a); the sign of the permutation flips the
    # off-diagonal terms of an odd order.
    p = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    a = math.atan2(p * r[k][j], r[k][k])
    b = math.atan2(-p * r[k][i], math.hypot(r[i][i], r[j][i]))
    c = math.atan2(p * r[j][i], r[i][i])
    first = [0.0, 0.0, 0.0]
    first[i], first[j], first[k] = a, b, c
    if near is None:
        return tuple(first)
    second = [0.0, 0.0, 0.0]
    second[i], second[j], second[k] = a + math.pi, math.pi - b, c + math.pi
    candidates = [_wrapped_near(first, near), _wrapped_near(second, near)]
    return min(candidates, key=lambda e: sum((x - y) ** 2 for x, y in zip(e, near)))


def _wrapped_near(angles, near):
    return tuple(x + 2 * math.pi * round((n - x) / (2 * math.pi)) for x, n in zip(angles, near))


# ---------------------------------------------------------------- axis and angle


def axis_angle_to_quaternion(angle, axis):
    n = math.sqrt(sum(c * c for c in axis))
    if n == 0.0:
        # Blender treats a zero axis as no rotation.
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(angle / 2) / n
    return (math.cos(angle / 2), axis[0] * s, axis[1] * s, axis[2] * s)


def quaternion_to_axis_angle(q, near_axis):
    """(angle, axis) of q, angle in [0, 2 pi]; at no rotation the axis is
    undefined and `near_axis` is kept."""
    w, x, y, z = q
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return 0.0, tuple(near_axis)
    return 2.0 * math.atan2(s, w), (x / s, y / s, z / s)
