# SPDX-License-Identifier: Apache-2.0
"""Truncated Taylor-series arithmetic ("jets") with first-order sensitivities.

A :class:`Jet` holds the Taylor coefficients ``c[0..K-1]`` of a quantity
``x(tau) = sum_k c[k] tau**k`` truncated after ``K`` terms, for a whole numpy
array of quantities at once (``c`` has shape ``(K, *shape)``).  Optionally it
also carries directional derivatives of those coefficients with respect to
``nd`` parameters, ``d`` with shape ``(K, nd, *shape)``: this is the
``Y[0, k] + delta Y[1, k]`` construction of US 9,260,147, Appendix I, carried
out for ``nd`` directions at once (forward-mode algorithmic differentiation
on the coefficients, so Jacobians are exact, not finite differences).

The recurrences are the classical ones for power-series arithmetic, see
e.g. [1]_ (Sec. 13.2) and [2]_; every function ``f`` propagates the tangent as
``d f(x) = f'(x) * d x`` where ``f'(x)`` is itself a truncated series.

A right-hand side written once with ordinary arithmetic and this module's
:func:`sin`, :func:`cos`, :func:`exp`, :func:`log`, :func:`tanh`,
:func:`sqrt` works on floats, numpy arrays and jets alike.  Return vectors
as lists/tuples (or use :func:`stack`): a numpy object array of jets is not
supported.

References
----------
.. [1] A. Griewank, A. Walther, "Evaluating Derivatives", 2nd ed., SIAM, 2008.
.. [2] D. E. Knuth, "The Art of Computer Programming", vol. 2, Sec. 4.7.
"""
import numbers

import numpy as np

__all__ = ['Jet', 'sin', 'cos', 'exp', 'log', 'tanh', 'sqrt', 'stack', 'as_jet']


def _cauchy(a, b):
    """Return the truncated Cauchy product along axis 0 (broadcasting the other axes)."""
    K = a.shape[0]
    out = a[0] * b  # i = 0 term, with the broadcast shape
    for i in range(1, K):
        out[i:] += a[i] * b[:K - i]
    return out


def _expand(c):
    """View a value array ``(K, *s)`` as ``(K, 1, *s)`` to broadcast with tangents."""
    return c[:, None]


class Jet:
    """Truncated Taylor series of an array, with optional directional tangents.

    Parameters
    ----------
    c : array_like, shape (K, *shape)
        Taylor coefficients, ``c[k]`` multiplies ``tau**k``.
    d : array_like, shape (K, nd, *shape), optional
        Tangents: ``d[k, j]`` is the derivative of ``c[k]`` along direction ``j``.
    """

    __array_priority__ = 1000  # make numpy defer to Jet's reflected operators

    def __init__(self, c, d=None):
        self.c = np.asarray(c, dtype=float)
        self.d = None if d is None else np.asarray(d, dtype=float)

    @classmethod
    def _new(cls, c, d):
        """Construct from float arrays without conversion (internal fast path)."""
        obj = cls.__new__(cls)
        obj.c = c
        obj.d = d
        return obj

    # ----------------------------------------------------------- structure
    @property
    def order(self):
        """Number of retained coefficients ``K``."""
        return self.c.shape[0]

    @property
    def shape(self):
        """Shape of the represented array (without the order axis)."""
        return self.c.shape[1:]

    @property
    def nd(self):
        """Number of tangent directions (0 if none)."""
        return 0 if self.d is None else self.d.shape[1]

    def __len__(self):
        return self.c.shape[1]

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, idx):
        if isinstance(idx, int):
            return Jet._new(self.c[:, idx], None if self.d is None else self.d[:, :, idx])
        if not isinstance(idx, tuple):
            idx = (idx,)
        c = self.c[(slice(None),) + idx]
        d = None if self.d is None else self.d[(slice(None), slice(None)) + idx]
        return Jet._new(c, d)

    def __repr__(self):
        return f'Jet(order={self.order}, shape={self.shape}, nd={self.nd})'

    def _like(self, x):
        """Return ``x`` as a Jet with this jet's order (constants get no tangent)."""
        if isinstance(x, Jet):
            return x
        x = np.asarray(x, dtype=float)
        c = np.zeros((self.order,) + x.shape)
        c[0] = x
        return Jet(c)

    # ----------------------------------------------------------- arithmetic
    def __neg__(self):
        return Jet._new(-self.c, None if self.d is None else -self.d)

    def __pos__(self):
        return self

    def __add__(self, other):
        if not isinstance(other, Jet):
            if isinstance(other, (float, int)):
                c = self.c.copy()
                c[0] += other
                return Jet._new(c, self.d)
            c = self.c + 0.0 * np.asarray(other)  # broadcast shape
            c[0] = c[0] + other
            d = self.d
            if d is not None and d.shape[2:] != c.shape[1:]:
                d = np.broadcast_to(d, d.shape[:2] + c.shape[1:])
            return Jet._new(c, d)
        d = _add_tangents(self.d, other.d)
        return Jet._new(self.c + other.c, d)

    __radd__ = __add__

    def __sub__(self, other):
        return self + (-other)

    def __rsub__(self, other):
        return (-self) + other

    def __mul__(self, other):
        if not isinstance(other, Jet):
            if not isinstance(other, (float, int)):
                other = np.asarray(other, dtype=float)
            return Jet._new(self.c * other, None if self.d is None else self.d * other)
        c = _cauchy(self.c, other.c)
        d = None
        if self.d is not None:
            d = _cauchy(self.d, _expand(other.c))
        if other.d is not None:
            t = _cauchy(_expand(self.c), other.d)
            d = t if d is None else d + t
        return Jet._new(c, d)

    __rmul__ = __mul__

    def __truediv__(self, other):
        if not isinstance(other, Jet):
            return self * (1.0 / np.asarray(other, dtype=float))
        return self * other.reciprocal()

    def __rtruediv__(self, other):
        return self.reciprocal() * other

    def reciprocal(self):
        """Return ``1 / x`` (requires a non-zero constant term)."""
        a = self.c
        K = self.order
        y = np.zeros_like(a)
        y[0] = 1.0 / a[0]
        for k in range(1, K):
            y[k] = -(a[1:k + 1] * y[k - 1::-1]).sum(axis=0) * y[0]
        d = None
        if self.d is not None:
            # d(1/x) = -(1/x)**2 dx
            y2 = _cauchy(y, y)
            d = -_cauchy(_expand(y2), self.d)
        return Jet(y, d)

    def __pow__(self, n):
        if isinstance(n, numbers.Integral) or (
                isinstance(n, numbers.Real) and float(n).is_integer()):
            n = int(n)
            if n < 0:
                return (self ** (-n)).reciprocal()
            result = None
            base = self
            while n:
                if n & 1:
                    result = base if result is None else result * base
                n >>= 1
                if n:
                    base = base * base
            return result if result is not None else self._like(np.ones(self.shape))
        if n == 0.5:
            return self.sqrt()
        return (self.log() * n).exp()

    def __rpow__(self, base):
        return (self * np.log(base)).exp()

    def __matmul__(self, other):
        other = np.asarray(other, dtype=float)
        return Jet(self.c @ other, None if self.d is None else self.d @ other)

    def __rmatmul__(self, other):
        A = np.asarray(other, dtype=float)
        c = np.einsum('ij,kj->ki', A, self.c)
        d = None if self.d is None else np.einsum('ij,kdj->kdi', A, self.d)
        return Jet(c, d)

    def sum(self, axis=None):
        """Sum over the array axes (the order axis is kept)."""
        if axis is None:
            ax_c = tuple(range(1, self.c.ndim))
            ax_d = tuple(range(2, self.c.ndim + 1))
        else:
            ax_c = axis + 1 if axis >= 0 else axis
            ax_d = axis + 2 if axis >= 0 else axis
        d = None if self.d is None else self.d.sum(axis=ax_d)
        return Jet(self.c.sum(axis=ax_c), d)

    # ----------------------------------------------------------- functions
    def _chain(self, value, fprime):
        """Jet with coefficients ``value`` and tangent ``fprime * dx``."""
        d = None
        if self.d is not None:
            d = _cauchy(_expand(fprime), self.d)
        return Jet(value, d)

    def exp(self):
        """Exponential: ``k y[k] = sum_j j x[j] y[k-j]``."""
        x = self.c
        K = self.order
        y = np.zeros_like(x)
        y[0] = np.exp(x[0])
        jx = np.arange(K).reshape((K,) + (1,) * (x.ndim - 1)) * x
        for k in range(1, K):
            y[k] = (jx[1:k + 1] * y[k - 1::-1]).sum(axis=0) / k
        return self._chain(y, y)

    def log(self):
        """Natural logarithm (requires a positive constant term)."""
        x = self.c
        K = self.order
        y = np.zeros_like(x)
        y[0] = np.log(x[0])
        j = np.arange(K).reshape((K,) + (1,) * (x.ndim - 1))
        for k in range(1, K):
            s = ((j[1:k] * y[1:k]) * x[k - 1:0:-1]).sum(axis=0) if k > 1 else 0.0
            y[k] = (x[k] - s / k) / x[0]
        return self._chain(y, self.reciprocal().c)

    def _sincos(self):
        x = self.c
        K = self.order
        s = np.zeros_like(x)
        c = np.zeros_like(x)
        s[0] = np.sin(x[0])
        c[0] = np.cos(x[0])
        jx = np.arange(K).reshape((K,) + (1,) * (x.ndim - 1)) * x
        for k in range(1, K):
            s[k] = (jx[1:k + 1] * c[k - 1::-1]).sum(axis=0) / k
            c[k] = -(jx[1:k + 1] * s[k - 1::-1]).sum(axis=0) / k
        return s, c

    def sin(self):
        """Sine."""
        s, c = self._sincos()
        return self._chain(s, c)

    def cos(self):
        """Cosine."""
        s, c = self._sincos()
        return self._chain(c, -s)

    def tanh(self):
        """Hyperbolic tangent: ``y' = (1 - y**2) x'``."""
        x = self.c
        K = self.order
        y = np.zeros_like(x)
        w = np.zeros_like(x)  # w = 1 - y**2
        y[0] = np.tanh(x[0])
        w[0] = 1.0 - y[0] ** 2
        jx = np.arange(K).reshape((K,) + (1,) * (x.ndim - 1)) * x
        for k in range(1, K):
            y[k] = (jx[1:k + 1] * w[k - 1::-1]).sum(axis=0) / k
            w[k] = -(y[:k + 1] * y[k::-1]).sum(axis=0)
        return self._chain(y, w)

    def sqrt(self):
        """Square root (requires a positive constant term)."""
        x = self.c
        K = self.order
        y = np.zeros_like(x)
        y[0] = np.sqrt(x[0])
        for k in range(1, K):
            s = (y[1:k] * y[k - 1:0:-1]).sum(axis=0) if k > 1 else 0.0
            y[k] = (x[k] - s) / (2.0 * y[0])
        return self._chain(y, Jet(2.0 * y).reciprocal().c)


def _add_tangents(d1, d2):
    if d1 is None:
        return d2
    if d2 is None:
        return d1
    return d1 + d2


def _dispatch(name, npfun):
    def f(x):
        if isinstance(x, Jet):
            return getattr(x, name)()
        return npfun(x)
    f.__name__ = name
    f.__doc__ = (f'{name}(x) for floats, arrays and :class:`Jet` '
                 f'(numpy.{npfun.__name__} on non-jets).')
    return f


sin = _dispatch('sin', np.sin)
cos = _dispatch('cos', np.cos)
exp = _dispatch('exp', np.exp)
log = _dispatch('log', np.log)
tanh = _dispatch('tanh', np.tanh)
sqrt = _dispatch('sqrt', np.sqrt)


def as_jet(x, order, shape=None):
    """Return ``x`` as a Jet of ``order`` coefficients (constants padded with zeros)."""
    if isinstance(x, Jet):
        return x
    x = np.asarray(x, dtype=float)
    if shape is not None:
        x = np.broadcast_to(x, shape)
    c = np.zeros((order,) + x.shape)
    c[0] = x
    return Jet(c)


def stack(items):
    """Stack a sequence of jets/numbers into one Jet along a new last axis.

    If no item is a Jet, return ``numpy.array(items, dtype=float)``.
    """
    jets = [x for x in items if isinstance(x, Jet)]
    if not jets:
        return np.array(items, dtype=float)
    K = jets[0].order
    nd = max(j.nd for j in jets)
    shape = jets[0].shape
    if any(j.shape != shape for j in jets):
        shape = np.broadcast_shapes(*[j.shape for j in jets])
    n = len(items)
    c = np.zeros((K,) + shape + (n,))
    d = np.zeros((K, nd) + shape + (n,)) if nd else None
    for i, x in enumerate(items):
        if isinstance(x, Jet):
            c[..., i] = x.c
            if nd and x.d is not None:
                d[..., i] = x.d
        else:
            c[0, ..., i] = x
    return Jet._new(c, d)
