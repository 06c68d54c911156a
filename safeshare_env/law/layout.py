r"""The one table of the law's data layout: every store's columns and every constant's slot.

The compiled law (:mod:`safeshare_env.law`) keeps its per-env state in a few packed stores and
its constants in a few padded arrays, so that one call costs a dozen array arguments whatever
the problem's size. Nothing else writes an offset: the Python views (:func:`layout`, the
``Column`` attributes of the law objects) and the kernels' compiled accessors (the ``ZF_*``,
``ZI_*``, ``ZB_*``, ``ZO_*``, ``IO_*`` offsets read through :func:`col`; the ``F_*``, ``I_*``,
``D_*``, ``P_*`` slots) are generated here from :data:`STORES`, :data:`CONSTANTS`, :data:`DIMS`
and :data:`PARAMS`. ``tests/test_layout.py`` checks every offset against the table.

Stores (rows: envs; the widths' names are the problem's dimensions):

- ``ZF`` floats of the law: the free-running intent; for output feedback what the step's info reads;
- ``ZI`` ints: authority (``-1`` the operator, else the group), the faces of the obstacles, totals;
- ``ZB`` bools: the active rows, the step's flags;
- ``ZO`` the observer: ``x̂``, the previous sample, its time, the declared error bound;
- ``IO`` one operator step's inputs (``u_h, d, t``) and outputs.

A width is an expression in ``n, R, n_obs`` (affine: its offsets are too, so a compiled accessor
is four products); a column marked ``output`` exists under output feedback only (it ends its store).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

from numba import njit

from .._jit import JIT, JIT_INLINE  # noqa: F401  (the kernels' options, re-exported)

#: infinity as a plain float constant (``np.inf`` in a kernel costs a lookup per use)
INF = math.inf

#: store -> columns ``(name, width[, "output"])``
STORES: dict[str, tuple[tuple[str, ...], ...]] = {
    "ZF": (
        ("p_d", "n"), ("v_d", "n"),
        ("u_prev", "n", "output"), ("E", "1", "output"), ("e_p", "n", "output"), ("xh", "R", "output"),
        ("xhd", "R", "output"),
    ),
    "ZI": (
        ("authority", "1"), ("face", "n_obs"), ("total_interventions", "1"), ("total_intervened_steps", "1"),
        ("total_controller_inner_steps", "1"), ("total_emergencies", "1"), ("total_guard_fires", "1"),
        ("total_bound_fallbacks", "1"), ("held", "1"),
    ),
    "ZB": (("active", "R"), ("step_intervened", "1"), ("step_engaged", "1"), ("step_fallback", "1"), ("fresh", "1")),
    "ZO": (("x_hat", "2*n"), ("y_prev", "n"), ("t", "1"), ("e0_bound", "1")),
    "IO": (
        ("u_h", "n"), ("d", "n"), ("t", "1"), ("u_sum", "n"), ("viol", "1"), ("min_inner", "1"), ("all_uh", "1"),
        ("law_state", "2*n"), ("region", "1"), ("n_events", "1"), ("margin", "1"),
        # the law's info of the step, copied from ZI/ZB by whichever kernel finished it
        # (:func:`report_info`), so that the single env's info is read from one row
        ("authority", "1"), ("intervened", "1"), ("total_interventions", "1"), ("total_intervened_steps", "1"),
        ("total_guard_fires", "1"),
        # output feedback's info (:func:`report_estimate`)
        ("estimate", "2*n", "output"), ("estimation_error", "2*n", "output"), ("error_bound", "1", "output"),
        ("error_bound_fallback", "1", "output"), ("total_bound_fallbacks", "1", "output"),
    ),
}
_DIM_NAMES = ("n", "R", "n_obs")

#: the pass-through stages' own tables, fixed per compiled size (``n, R`` and ``m`` the set's outer
#: rows): their closures take the offsets as Python ints. ``stage_C``: the state stage's constants
#: (a tuple); ``stage_Z``: its workspace rows; ``ostage_C``, ``ostage_Z``: the output stage's
#: constants (an array) and workspace columns (one row per candidate env)
STAGE_TABLES: dict[str, tuple[tuple[str, str], ...]] = {
    "stage_C": (
        ("A", "4*n*n"), ("B", "2*n*n"), ("S", "R*n"), ("T", "R"), ("SD", "R*n"), ("So", "m*n"), ("To", "m"),
        ("b1", "1"), ("lim", "1"), ("h", "1"), ("b2", "1"), ("delta", "1"),
    ),
    "stage_Z": (
        ("xa", "2*n"), ("xb", "2*n"), ("u", "n"), ("ok", "1"), ("viol", "1"), ("mi", "1"), ("t", "1"),
    ),
    "ostage_C": (
        ("A", "4*n*n"), ("B", "2*n*n"), ("Phi", "4*n*n"), ("Gu", "2*n*n"), ("Gy0", "2*n*n"), ("Gy1", "2*n*n"),
        ("L1", "n*n"), ("S", "R*n"), ("T", "R"), ("SD", "R*n"), ("c", "R"), ("a_p", "R"), ("a_pi", "R"),
        ("kappa", "R"), ("So", "m*n"), ("To", "m"), ("b1", "1"), ("b2", "1"), ("lim", "1"), ("h", "1"),
        ("alpha", "1"), ("beta", "1"), ("floor", "1"), ("e0decl", "1"), ("CAd", "1"),
    ),
    "ostage_Z": (
        ("xs", "2*n"), ("xh", "2*n"), ("xl", "2*n"), ("xn", "2*n"), ("yp", "n"), ("up", "n"), ("uh", "n"),
        ("ep", "n"), ("vc", "n"), ("xr", "R"), ("xdr", "R"), ("act", "R"), ("tob", "1"), ("e0", "1"), ("ok", "1"),
        ("vi", "1"), ("mi", "1"), ("mg", "1"), ("t", "1"), ("E", "1"), ("ex0", "1"), ("ex1", "1"), ("ex2", "1"), ("bd", "1"),
        ("gain", "1"), ("us", "n"),
    ),
}

#: the constants: ``(name, kind, shape)``, kind ``"m"`` a matrix, ``"v"`` a vector; the float ones
#: first (``CM``/``CV``), then the int ones (``CIM``/``CIV``, after :data:`NF`), zero-padded
CONSTANTS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("S", "m", ("R", "n")), ("T", "v", ("R",)), ("gS", "m", ("Gn", "n")), ("gSi", "m", ("Gn", "n")),
    ("M", "m", ("n", "n")), ("Km", "m", ("n", "n")), ("Gm", "m", ("n", "n")), ("Minv", "m", ("n", "n")),
    ("Ad", "m", ("n2", "n2")), ("Bd", "m", ("n2", "n")), ("F", "m", ("n", "n2")), ("SD", "m", ("R", "n")),
    ("SpA", "m", ("R", "n2")), ("SpiA", "m", ("R", "n2")), ("SpB", "m", ("R", "n")), ("SpiB", "m", ("R", "n")),
    ("ilo", "v", ("n",)), ("ihi", "v", ("n",)), ("par", "v", ("npar",)), ("Ap", "m", ("n2", "n2")),
    ("Bp", "m", ("n2", "n")), ("So", "m", ("n_outer", "n")), ("To", "v", ("n_outer",)),
    ("Oa", "m", ("n_oface", "n")), ("Oc", "v", ("n_oface",)), ("Phi", "m", ("n2", "n2")),
    ("Gu", "m", ("n2", "n")), ("Gy0", "m", ("n2", "n")), ("Gy1", "m", ("n2", "n")), ("L1", "m", ("n", "n")),
    ("L2", "m", ("n", "n")), ("c", "v", ("R",)), ("a_p", "v", ("R",)), ("a_pi", "v", ("R",)),
    ("g_p", "v", ("R",)), ("g_pi", "v", ("R",)), ("kappa", "v", ("R",)), ("c_sd", "v", ("R",)),
    ("nu_gain", "v", ("n_nu",)), ("CAdp", "v", ("one",)), ("Ar", "m", ("n2", "n2")), ("Br", "m", ("n2", "n")),
    ("W", "m", ("n3", "n2")), ("w0", "v", ("n3",)), ("wlim", "v", ("n3",)), ("f0", "v", ("n",)),
    ("tube_p", "v", ("R",)), ("tube_pi", "v", ("R",)), ("f0s", "m", ("n_combo", "n")), ("w0s", "m", ("n_combo", "n3")),
    ("tube_sp", "v", ("R",)), ("tube_spi", "v", ("R",)), ("w_budget", "v", ("n3",)), ("w_jump", "v", ("n3",)),
    ("e_pos", "v", ("n_nu",)),
)
#: the int constants (their slots follow the float ones)
INT_CONSTANTS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("groups", "m", ("G", "n")), ("member", "m", ("G", "R")), ("group_ok", "v", ("G",)), ("owner", "v", ("R",)),
    ("ob_owner", "v", ("n_oface",)), ("combo_w", "v", ("R",)),
)
#: the number of float slots
NF = len(CONSTANTS)
#: name -> ``(slot, kind, shape)`` (an int constant's slot counts from ``NF``)
SHAPES = {name: (k, kind, shape) for k, (name, kind, shape) in enumerate(CONSTANTS + INT_CONSTANTS)}
#: dimensions and flags, in ``DIM``
DIMS = ("n", "R", "G", "n_obs", "n_outer", "n_oface", "n_sobs", "guard", "rowc", "mode", "n_nu", "n_combo")
#: scalar parameters, in the ``par`` vector
PARAMS = (
    "b1", "b2", "eta", "gamma", "eps", "delta", "hyst", "ispd", "h", "umax",
    "alpha", "beta", "floor", "e0decl", "e0cap", "limit", "release", "rsamples", "dwell", "same_model",
    "ubound", "xfloor", "tube",
)
N_PAR = len(PARAMS)

#: release rules of the switch (14), and their codes in ``par[P_RELEASE]``
RELEASE_RULES = ("paper", "predictive", "dwell")
#: modes: unfiltered, state feedback, output feedback
MODES = ("none", "state", "output")


def _width(expr: str, dims: dict[str, int]) -> int:
    return int(eval(expr, {"__builtins__": {}}, dims))  # noqa: S307 (the table's own expressions)


def layout(store: str, output: bool = True, **dims: int) -> dict[str, slice]:
    """Columns of ``store`` (:data:`STORES`, :data:`STAGE_TABLES`) for the problem's dimensions
    (``n``, ``R``, ``n_obs``, ``m``: the ones its widths name), with ``"_width"`` its width;
    ``output=False`` leaves out the columns of output feedback."""
    table = STORES.get(store) or STAGE_TABLES.get(store)
    if table is None:
        raise ValueError(f"unknown store {store!r}; expected one of {sorted(STORES) + sorted(STAGE_TABLES)}")
    env = {k: 0 for k in (*_DIM_NAMES, "m")}
    env.update({k: int(v) for k, v in dims.items()})
    key = (store, bool(output), tuple(env.values()))
    out = _LAYOUTS.get(key)
    if out is None:  # (each law and env reads its layouts when built: evaluated once per size)
        out, k = {}, 0
        for name, width, *flags in table:
            if "output" in flags and not output:
                continue
            w = _width(width, env)
            out[name] = slice(k, k + w)
            k += w
        out["_width"] = slice(k, k)
        _LAYOUTS[key] = out
    return dict(out)


#: :func:`layout`'s tables, by store, output flag and dimensions
_LAYOUTS: dict[tuple, dict[str, slice]] = {}


def _affine_offsets(store: str) -> dict[str, tuple[int, int, int, int]]:
    """Each column's offset as ``(a_n, a_R, a_obs, c)``: ``a_n n + a_R R + a_obs n_obs + c``."""
    base = layout(store)
    unit = {d: layout(store, **{d: 1}) for d in _DIM_NAMES}
    out = {}
    for name, sl in base.items():
        c = sl.start
        out[name] = (*(unit[d][name].start - c for d in _DIM_NAMES), c)
    # affine: check at a second point
    probe = {"n": 3, "R": 7, "n_obs": 2}
    got = layout(store, **probe)
    for name, (a, b, o, c) in out.items():
        if a * 3 + b * 7 + o * 2 + c != got[name].start:
            raise ValueError(f"store {store}: column {name}'s offset is not affine in {_DIM_NAMES}")
    return out


def starts(store: str, **dims: int) -> dict[str, int]:
    """:func:`layout`'s column starts as plain ints (the stages' closure constants)."""
    return {k: v.start for k, v in layout(store, **dims).items()}


#: every store's compiled offsets, ``OFFSETS[store][column] = (a_n, a_R, a_obs, c)``
OFFSETS = {store: _affine_offsets(store) for store in STORES}


@njit(**JIT_INLINE)
def col(off, n, R, n_obs):
    """A column's offset from its affine coefficients ``off`` (:data:`OFFSETS`)."""
    return off[0] * n + off[1] * R + off[2] * n_obs + off[3]


#: the ``ZI`` columns the step's info reports, each copied to the ``IO`` column of its name
#: (:func:`report_info`; ``IO``'s ``intervened`` comes from ``ZB``'s ``step_intervened``)
INFO_INTS = ("authority", "total_interventions", "total_intervened_steps", "total_guard_fires")
#: :func:`report_info`'s columns as affine offsets (:data:`OFFSETS`): ``IO``'s, ``ZI``'s, ``ZB``'s flag
#: (not named ``IO_*``: :func:`_generated` writes one name per column there)
INFO_IO = tuple(OFFSETS["IO"][k] for k in ("intervened", *INFO_INTS))
INFO_ZI = tuple(OFFSETS["ZI"][k] for k in INFO_INTS)
INFO_ZB = OFFSETS["ZB"]["step_intervened"]
#: :func:`report_estimate`'s ``IO`` columns and their sources (``ZO``'s ``x_hat``, ``ZF``'s ``E``,
#: ``ZB``'s ``step_fallback``, ``ZI``'s ``total_bound_fallbacks``), as affine offsets
ESTIMATE_IO = tuple(OFFSETS["IO"][k] for k in ("law_state", "estimate", "estimation_error", "error_bound",
                                               "error_bound_fallback", "total_bound_fallbacks"))
ESTIMATE_SOURCES = (OFFSETS["ZO"]["x_hat"], OFFSETS["ZF"]["E"], OFFSETS["ZB"]["step_fallback"],
                    OFFSETS["ZI"]["total_bound_fallbacks"])


@njit(**JIT_INLINE)
def report_info(IO, i, ZI, ZB, n, R, n_obs):
    """Env ``i``'s law info of the step into its ``IO`` columns: ``intervened`` from ``ZB``'s
    ``step_intervened``, then authority and the totals from ``ZI`` (:data:`INFO_INTS`)."""
    IO[i, col(INFO_IO[0], n, R, n_obs)] = 1.0 if ZB[i, col(INFO_ZB, n, R, n_obs)] else 0.0
    for k in range(len(INFO_ZI)):
        IO[i, col(INFO_IO[k + 1], n, R, n_obs)] = ZI[i, col(INFO_ZI[k], n, R, n_obs)]


@njit(**JIT_INLINE)
def report_estimate(IO, i, ZO, ZF, ZB, ZI, n, R, n_obs):
    """Env ``i``'s observer info of the step into ``IO`` (output feedback): the estimate ``x̂``
    (``ZO``), its error ``x - x̂`` against the state at the law's last sample (``IO``'s
    ``law_state``, written before), the error bound ``E``, the step's fallback flag and the
    episode's fallbacks (:data:`ESTIMATE_IO`). For evaluation only: the law never reads them back."""
    c_ls, c_est = col(ESTIMATE_IO[0], n, R, n_obs), col(ESTIMATE_IO[1], n, R, n_obs)
    c_err = col(ESTIMATE_IO[2], n, R, n_obs)
    z_x = col(ESTIMATE_SOURCES[0], n, R, n_obs)
    for r in range(2 * n):
        IO[i, c_est + r] = ZO[i, z_x + r]
        IO[i, c_err + r] = IO[i, c_ls + r] - ZO[i, z_x + r]
    IO[i, col(ESTIMATE_IO[3], n, R, n_obs)] = ZF[i, col(ESTIMATE_SOURCES[1], n, R, n_obs)]
    IO[i, col(ESTIMATE_IO[4], n, R, n_obs)] = 1.0 if ZB[i, col(ESTIMATE_SOURCES[2], n, R, n_obs)] else 0.0
    IO[i, col(ESTIMATE_IO[5], n, R, n_obs)] = ZI[i, col(ESTIMATE_SOURCES[3], n, R, n_obs)]


def _generated() -> dict[str, object]:
    """The module-level constants the kernels read (numba freezes module ints and tuples)."""
    g: dict[str, object] = {}
    for store, cols in OFFSETS.items():
        for name, off in cols.items():
            g[f"{store}_{name.lstrip('_').upper()}"] = off
    for name, (slot, _, _) in SHAPES.items():
        g[("I_" if slot >= NF else "F_") + name] = slot
    for k, name in enumerate(DIMS):
        g[f"D_{name}"] = k
    for k, name in enumerate(PARAMS):
        g[f"P_{name.upper()}"] = k
    for k, name in enumerate(RELEASE_RULES):
        g[f"REL_{name.upper()}"] = k
    for k, name in enumerate(MODES):
        g[f"MODE_{name.upper()}"] = k
    return g


GENERATED = _generated()
globals().update(GENERATED)


def workspace_sizes(n: int, R: int, G: int) -> tuple[int, int, int]:
    """``(W, WB, WI)`` sizes of :func:`~safeshare_env.law.step.step_envs`' scratch for a problem of
    dimension ``n``, ``R`` rows and ``G`` groups."""
    return 15 * n + 9 * R + 32 * (R + n) + 64, 3 * R + 1, G + 1


#: the package's other modules with compiled kernels (besides ``law/``), whose sources key the cache
KERNEL_FILES = ("_vector_kernels.py", "_set_kernels.py", "_jit.py")


def _clear_stale_kernels() -> None:
    """Numba's cache keys a kernel by its own source file only, not by this table, which its
    offsets and slots come from, nor by the sources of the kernels it calls: when the table or
    a kernel's source changes, drop the package's cached kernels (in its ``__pycache__`` folders)
    before any is loaded, so that none keeps old offsets or old callees. A digest of the table and
    the sources, kept beside them, tells. Runs at import; nothing to do on a fresh
    install or an unchanged table (a read-only install keeps numba's own cache rules)."""
    table = (STORES, STAGE_TABLES, CONSTANTS, INT_CONSTANTS, DIMS, PARAMS, RELEASE_RULES, MODES)
    package = Path(__file__).resolve().parents[1]
    # numba also keys a cached kernel by its own file only, not by the files of the kernels it
    # calls (step_envs inlines switch_period, certified_limit, ...): the kernels' sources count too
    sources = sorted((package / "law").glob("*.py")) + [package / f for f in KERNEL_FILES]
    h = hashlib.sha1(repr(table).encode())
    for f in sources:
        try:
            h.update(f.read_bytes())
        except OSError:
            pass
    digest = h.hexdigest()
    stamp = Path(__file__).with_name("__pycache__") / "layout.sha1"
    try:
        if stamp.read_text() == digest:
            return
    except OSError:
        pass
    try:
        for f in (*package.rglob("__pycache__/*.nbi"), *package.rglob("__pycache__/*.nbc")):
            f.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass


_clear_stale_kernels()
