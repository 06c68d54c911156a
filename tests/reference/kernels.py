"""The compiled law's functions (:mod:`safeshare_env.law`) called from Python, for the property tests.

The kernels write into preallocated arrays and take one env (one group) at a time; these
wrappers allocate the outputs and the scratch, so that a test calls the very functions that run
in production: the reference (6) :func:`~safeshare_env.law.reference.saturated_reference`, the
controller (9) :func:`~safeshare_env.law.backstepping.backstepping_acceleration`, the Lyapunov
function (13) :func:`~safeshare_env.law.backstepping.group_lyapunov`, the regions (5)
:func:`~safeshare_env.law.regions.row_in_danger` / :func:`~safeshare_env.law.regions.row_safe`
and the certificate's limit :func:`~safeshare_env.law.certificate.certified_limit`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from safeshare_env.filters.certificate import BrakingCertificate
from safeshare_env.law import backstepping as _bs
from safeshare_env.law import certificate as _cert
from safeshare_env.law import reference as _ref
from safeshare_env.law import regions as _reg

__all__ = ["reference", "acceleration", "lyapunov", "regions", "limit"]


def _f(a) -> NDArray:
    return np.ascontiguousarray(a, dtype=np.float64)


def reference(m, md, mdd, eps: float, gamma: float) -> tuple[NDArray, NDArray, NDArray]:
    """(6) on the rows ``m, m', m''`` (1-D): ``(x_r, x_r', x_r'')``."""
    m, md, mdd = _f(m), _f(md), _f(mdd)
    out = tuple(np.empty_like(m) for _ in range(3))
    _ref.saturated_reference(m, md, mdd, float(eps), float(gamma), *out, len(m))
    return out


def acceleration(S, Si, x, xd, v, x_r, xr_d, xr_dd, eta: float, row_coordinates: bool = True,
                 x_floor: float = _bs.X_FLOOR, recover: bool = False, offset=None, offset_rate=None) -> NDArray:
    """The commanded acceleration (9) of one group (``n`` rows); ``offset``, ``offset_rate``: the
    output feedback's ``o, o'`` (none: state feedback); ``recover``: the certificate's recovery
    off the model."""
    n = len(x)
    a = np.empty(n)
    has_off = offset is not None
    o = _f(offset) if has_off else np.zeros(n)
    od = _f(offset_rate) if has_off else np.zeros(n)
    _bs.backstepping_acceleration(_f(S), _f(Si), _f(x), _f(xd), _f(v), _f(x_r), _f(xr_d), _f(xr_dd), float(eta),
                                  o, od, has_off, bool(row_coordinates), float(x_floor), bool(recover), a,
                                  np.empty(6 * n), n)
    return a


def lyapunov(S, Si, x, v, x_r, xr_d, row_coordinates: bool = True) -> float:
    """(13) of one group (``inf`` with a row at or beyond its boundary)."""
    n = len(x)
    return float(_bs.group_lyapunov(_f(S), _f(Si), _f(x), _f(v), _f(x_r), _f(xr_d), bool(row_coordinates),
                                    np.empty(3 * n), n))


def regions(x, xd, b1: float, b2: float) -> tuple[NDArray, NDArray]:
    """(5) per row, element by element: ``(danger, safe)`` shaped like ``x``."""
    x, xd = np.broadcast_arrays(_f(x), _f(xd))
    danger = np.array([_reg.row_in_danger(a, b, float(b1)) for a, b in zip(x.ravel(), xd.ravel())], dtype=bool)
    safe = np.array([_reg.row_safe(a, b, float(b2)) for a, b in zip(x.ravel(), xd.ravel())], dtype=bool)
    return danger.reshape(x.shape), safe.reshape(x.shape)


def limit(cert: BrakingCertificate, y, u_nom, active) -> tuple[NDArray, NDArray, NDArray]:
    """The certificate's limit of ``u_nom`` (state feedback) for each row of ``y`` ``(N, 2n)``:
    ``(theta (N,), u (N, n), blocked (N, R))``, env by env as the kernels run it."""
    y, u_nom = _f(y), _f(u_nom)
    active = np.ascontiguousarray(active, dtype=np.bool_)
    N, n = u_nom.shape
    R = len(cert.S)
    theta = np.empty(N)
    u = np.empty((N, n))
    blocked = np.zeros((N, R), dtype=np.bool_)
    zero = np.zeros(R)
    mats = [_f(a) for a in (cert.S, cert.T, cert.SD, cert.Ad, cert.Bd, cert.F, cert.f0, cert.Sp_Ad, cert.Spi_Ad,
                            cert.Sp_Bd, cert.Spi_Bd, cert.Wr, cert.w0, cert.wlim)]
    wk = np.empty(8 * n)
    for i in range(N):
        theta[i] = _cert.certified_limit(y[i], u_nom[i], active[i], *mats, float(cert.u_max), float(cert.delta), zero,
                                         zero, zero, zero, False, u[i], blocked[i], wk, n, R)
    return theta, u, blocked
