import numpy as np
import pytest

from safeshare_env.sets import AdmissibleSet, Polytope, box_17, random_polytope, set_18, square_example


def test_rows_are_normalised_and_margin_is_distance():
    P = Polytope(S=[[-2.0, 0.0], [0.0, 3.0]], T=[-2.0, -3.0])
    np.testing.assert_allclose(np.linalg.norm(P.S, axis=1), 1.0)
    assert P.margin([0.0, 0.0]) == pytest.approx(1.0)
    assert P.margin([-1.5, 0.0]) == pytest.approx(-0.5)


def test_groups_of_box_17_are_the_papers():
    A = AdmissibleSet(*box_17())
    assert sorted(map(tuple, A.rows.groups.tolist())) == [(0, 1), (0, 2)]


def test_square_has_four_corner_groups():
    A = AdmissibleSet(*square_example())
    assert len(A.rows.groups) == 4


def test_set_18_membership():
    S, T, obs = set_18()
    A = AdmissibleSet(S, T, obs)
    assert A.contains([3.0, 1.5]) == False  # noqa: E712  (diamond centre)
    assert A.contains([3.0, 2.5])
    assert A.contains([3.0, 0.9])
    assert not A.contains([0.0, 3.1])


def test_m_less_than_n_is_completed_with_virtual_rows():
    A = AdmissibleSet(S=[[0.0, 1.0]], T=[-1.0])
    assert (A.rows.owner == -2).sum() == 2  # a far pair on both sides of the free direction
    assert len(A.rows.groups) >= 1


def test_empty_set_is_refused():
    with pytest.raises(ValueError, match="P_a = .* is empty"):
        AdmissibleSet(S=[[1.0, 0.0], [-1.0, 0.0]], T=[1.0, 1.0])  # p1 <= -1 and p1 >= 1


def test_assumption_1_is_checked():
    # three lines through the origin's neighbour (1, 1): p1 <= 1, p2 <= 1, p1 + p2 <= 2
    with pytest.raises(ValueError, match="Assumption 1 is broken"):
        AdmissibleSet(S=[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [-1.0, -1.0]], T=[-1.0, -1.0, -2.0, -5.0])


def test_zero_row_and_shape_errors():
    with pytest.raises(ValueError, match="zero row"):
        Polytope(S=[[0.0, 0.0], [1.0, 0.0]], T=[-1.0, -1.0])
    with pytest.raises(ValueError, match=r"T has shape"):
        Polytope(S=[[1.0, 0.0]], T=[-1.0, -2.0])


def test_no_invertible_group():
    # two almost parallel faces meeting at one vertex: the only group is numerically singular
    with pytest.raises(ValueError, match="no invertible constraint group"):
        AdmissibleSet(S=[[1.0, 0.0], [1.0, 1e-8]], T=[-1.0, -1.0])


@pytest.mark.parametrize("n, m", [(2, 4), (2, 10), (3, 4), (3, 10)])
def test_random_polytopes_are_bounded(n, m, rng):
    S, T = random_polytope(rng, n, m)
    A = AdmissibleSet(S, T)
    lo, hi = A.outer.bounding_box(limit=100.0)
    assert np.all(np.abs(lo) < 50) and np.all(np.abs(hi) < 50)
    assert A.contains(np.zeros(n))


def _groups_by_loop(P):
    """The definition of the groups, one subset at a time (the oracle of the batched search)."""
    import itertools

    from safeshare_env.sets import GROUP_CONDITION_LIMIT

    rows, n = P.rows, P.n
    outer = np.isin(rows.owner, (-1, -2))
    out = []
    for idx in itertools.combinations(range(len(rows.S)), n):
        own = rows.owner[list(idx)]
        own = own[own >= 0]
        Si = rows.S[list(idx)]
        if len(np.unique(own)) != len(own) or np.linalg.cond(Si) >= GROUP_CONDITION_LIMIT:
            continue
        vertex = -np.linalg.inv(Si) @ rows.T[list(idx)]
        if np.max(rows.S[outer] @ vertex + rows.T[outer]) <= 1e-7 * max(1.0, float(np.max(np.abs(vertex)))):
            out.append(idx)
    return out


def test_the_batched_group_search_finds_the_groups_of_the_definition():
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(40):
        n = int(rng.integers(2, 5))
        S = rng.normal(size=(int(rng.integers(n + 1, 9)), n))
        obstacles = [(rng.normal(size=(n + 1, n)), rng.uniform(-1.0, -0.1, size=n + 1))] if rng.random() < 0.4 else []
        try:
            P = AdmissibleSet(S, -rng.uniform(0.5, 2.0, size=len(S)), obstacles)
        except ValueError:
            continue
        assert [tuple(g) for g in P.rows.groups] == _groups_by_loop(P)
        np.testing.assert_array_equal(P.rows.group_S_inv, np.linalg.inv(P.rows.S[P.rows.groups]))
        checked += 1
    assert checked >= 20


def test_assumption_1_names_the_first_rows_through_one_point():
    S = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [-1.0, -1.0]])
    with pytest.raises(ValueError, match=r"constraint rows \[0, 1, 2\] \(3 faces\) pass through one point \[1.0, 1.0\]"):
        AdmissibleSet(S, np.array([-1.0, -1.0, -2.0, -5.0]))
