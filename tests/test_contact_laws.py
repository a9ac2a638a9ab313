"""Normal-force laws, the pre-sliding friction law and material stiffness (thesis §2.1–2.2)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxbal import contact as C
from jaxbal.config import ConfigError

KN, DN = 8.5e6, 3.1e3


def test_new_law_values_and_no_sticky_force():
    z, zd = 1e-4, 0.5
    assert float(C.normal_force_new(z, zd, KN, DN)) == pytest.approx(
        KN * z**1.5 + DN * z**0.5 * zd, rel=1e-13)
    # moving apart fast: (2.16) would pull; (2.22) gives zero
    assert float(C.normal_force_new(z, -1.0, KN, DN)) == 0.0
    assert float(C.normal_force_new(z, -1.0, KN, DN, clamp=False)) < 0.0
    # out of contact
    for zz in (-1e-3, 0.0):
        assert float(C.normal_force_new(zz, 1.0, KN, DN)) == 0.0


def test_general_form_contains_the_three_laws():
    z, zd = 2e-4, -0.1
    k, lam = 1e6, 40.0
    g = C.normal_force_general
    assert float(g(z, zd, k, lam, 1.5, 0.5)) == pytest.approx(float(C.normal_force_new(z, zd, k, lam)))
    assert float(g(z, zd, k, lam, 1.5, 1.5)) == pytest.approx(
        float(C.normal_force_hunt_crossley(z, zd, k, lam)))
    assert float(g(z, zd, k, lam, 1.0, 0.0)) == pytest.approx(
        float(C.normal_force_linear(z, zd, k, lam)))


@pytest.mark.parametrize("law", C.LAWS)
@pytest.mark.parametrize("z", [-1e-3, -1e-12, 0.0, 1e-12, 1e-5])
@pytest.mark.parametrize("zd", [-0.7, 0.0, 0.7])
def test_values_and_gradients_finite_at_and_below_zero(law, z, zd):
    f = lambda z, zd, k, d: C.normal_force(law, z, zd, k, d)  # noqa: E731
    val = f(z, zd, KN, DN)
    grads = jax.grad(f, argnums=(0, 1, 2, 3))(z, zd, KN, DN)
    assert np.isfinite(float(val))
    assert all(np.isfinite(float(g)) for g in grads), grads
    if z < 0:
        assert float(val) == 0.0 and all(float(g) == 0.0 for g in grads)


def test_safe_pow_gradient_matches_central_differences():
    for p in (0.5, 1.5):
        for z in (1e-4, 3e-3):
            g = float(jax.grad(lambda x, p=p: C.safe_pow(x, p))(z))
            h = z * 1e-6
            fd = (float(C.safe_pow(z + h, p)) - float(C.safe_pow(z - h, p))) / (2 * h)
            assert g == pytest.approx(fd, rel=1e-7)


def test_normal_force_gradients_match_central_differences():
    z, zd = 3e-4, 0.2
    for law in C.LAWS:
        g = jax.grad(lambda z, d, law=law: C.normal_force(law, z, zd, KN, d),
                     argnums=(0, 1))(z, DN)
        hz, hd = 1e-9, 3.0  # F is linear in the damping, so a large step is exact
        fz = (float(C.normal_force(law, z + hz, zd, KN, DN)) -
              float(C.normal_force(law, z - hz, zd, KN, DN))) / (2 * hz)
        fd = (float(C.normal_force(law, z, zd, KN, DN + hd)) -
              float(C.normal_force(law, z, zd, KN, DN - hd))) / (2 * hd)
        assert float(g[0]) == pytest.approx(fz, rel=1e-6)
        assert float(g[1]) == pytest.approx(fd, rel=1e-6)


# ---------------------------------------------------------------------------------------------
# friction
# ---------------------------------------------------------------------------------------------

KT, DT, MU = 1.5 * KN, DN, 0.2


def _fn(z, zd=0.0):
    return C.normal_force_new(z, zd, KN, DN)


def test_stick_inside_cone():
    z = 1e-4
    v, u = jnp.array([1e-4, -2e-4]), jnp.array([1e-7, 0.0])
    fn = _fn(z)
    ft, du = C.friction_2d(z, v, u, fn, KT, DT, MU)
    expect = -math.sqrt(z) * (KT * u + DT * v)  # (2.26)
    assert float(jnp.linalg.norm(expect)) < MU * float(fn)
    np.testing.assert_allclose(ft, expect, rtol=1e-12)
    np.testing.assert_allclose(du, v, rtol=1e-12)  # the ground moves with the contact point


def test_slip_on_cone_and_rate_keeps_force_on_cone():
    z = 1e-4
    v, u = jnp.array([0.5, 0.3]), jnp.array([2e-6, -1e-6])
    fn = _fn(z)
    ft, du = C.friction_2d(z, v, u, fn, KT, DT, MU)
    fstick = -math.sqrt(z) * (KT * u + DT * v)
    assert float(jnp.linalg.norm(ft)) == pytest.approx(MU * float(fn), rel=1e-12)
    # same direction as f_stick (2.29)
    np.testing.assert_allclose(ft / jnp.linalg.norm(ft), fstick / jnp.linalg.norm(fstick),
                               rtol=1e-12)
    # the spring-damper force with the returned rate is exactly the friction force
    np.testing.assert_allclose(-math.sqrt(z) * (KT * u + DT * du), ft, rtol=1e-10)


def test_no_contact_ground_recovers_and_no_force():
    u = jnp.array([3e-6, -1e-6])
    for z in (-1e-4, 0.0):
        ft, du = C.friction_2d(z, jnp.array([0.2, 0.1]), u, _fn(z), KT, DT, MU)
        np.testing.assert_array_equal(ft, 0.0)
        np.testing.assert_allclose(du, -(KT / DT) * u, rtol=1e-14)
    # in contact geometrically but separating (F_n = 0 by (2.22)): also recovering
    ft, du = C.friction_2d(1e-4, jnp.array([0.2, 0.1]), u, _fn(1e-4, -5.0), KT, DT, MU)
    np.testing.assert_array_equal(ft, 0.0)


def test_friction_continuous_across_stick_slip_boundary():
    z, u = 1e-4, jnp.zeros(2)
    fn = float(_fn(z))
    vb = MU * fn / (math.sqrt(z) * DT)  # speed at which |f_stick| = mu F_n
    d = jnp.array([0.6, 0.8])
    below = C.friction_2d(z, (vb * (1 - 1e-9)) * d, u, fn, KT, DT, MU)
    above = C.friction_2d(z, (vb * (1 + 1e-9)) * d, u, fn, KT, DT, MU)
    for a, b in zip(below, above, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-12)


def test_soft_root_is_the_square_root_in_the_bulk_with_a_finite_slope_at_touch_down():
    z = jnp.array([-1e-4, 0.0, 1e-6, 7e-4, 2e-3])
    # eps = 0 is the square root to rounding (one ulp: z / sqrt(z))
    np.testing.assert_allclose(C.soft_root(z), C.safe_pow(z, 0.5), rtol=3e-16, atol=0)
    eps = 1e-5
    r = np.asarray(C.soft_root(z, eps))
    np.testing.assert_allclose(r, [0, 0, 1e-6 / math.sqrt(1e-6 + eps), 7e-4 / math.sqrt(7e-4 + eps),
                                   2e-3 / math.sqrt(2e-3 + eps)], rtol=1e-14)
    assert abs(r[3] / math.sqrt(7e-4) - 1) < 0.008  # within 0.8 % at the hopper's static z
    slope = jax.grad(lambda x: C.soft_root(x, eps))
    assert float(slope(1e-12)) == pytest.approx(1 / math.sqrt(eps), rel=1e-6)
    assert float(slope(0.0)) == 0.0 and math.isfinite(float(slope(-1e-4)))


def test_deformation_rate_jumps_at_touch_down_unless_blended_in():
    """(2.30) switches du/dt from recovery to s V at z = 0+ (s ~ mu zdot / |V|, not 0); the
    ``onset`` blend makes it continuous there and leaves the law unchanged beyond ``onset``."""
    v, u, zd = jnp.array([0.5, 0.0]), jnp.array([1e-6, 0.0]), 0.2
    recovery = -(KT / DT) * u
    z_plus = 1e-12
    _, du_jump = C.friction_2d(z_plus, v, u, C.normal_force_new(z_plus, zd, KN, DN), KT, DT, MU)
    # the jump: f_stick and mu F_n both ~ sqrt(z), so s -> mu D_n zd / |K_t u + D_t V| > 0
    s0 = MU * DN * zd / float(jnp.linalg.norm(KT * u + DT * v))
    np.testing.assert_allclose(du_jump, recovery + s0 * (v + (KT / DT) * u), rtol=1e-5)
    assert s0 > 0.05
    onset = 1e-4
    _, du_blend = C.friction_2d(z_plus, v, u, C.normal_force_new(z_plus, zd, KN, DN), KT, DT,
                                MU, onset)
    np.testing.assert_allclose(du_blend, recovery, atol=1e-9)
    for z in (onset, 3e-4):
        fn = C.normal_force_new(z, zd, KN, DN)
        a = C.friction_2d(z, v, u, fn, KT, DT, MU)
        b = C.friction_2d(z, v, u, fn, KT, DT, MU, onset)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-14)
    # the friction force itself never depends on the blend
    fn = C.normal_force_new(3e-5, zd, KN, DN)
    np.testing.assert_array_equal(C.friction_2d(3e-5, v, u, fn, KT, DT, MU)[0],
                                  C.friction_2d(3e-5, v, u, fn, KT, DT, MU, onset)[0])
    w = np.asarray(C.onset_weight(jnp.linspace(-1e-4, 2e-4, 7), onset))
    np.testing.assert_allclose(w, [0, 0, 0, 0.5, 1, 1, 1], atol=1e-12)


def test_friction_gradients_finite_at_zero_state_and_zero_penetration():
    def total(z, v, u):
        fn = C.normal_force_new(z, 0.1, KN, DN)
        ft, du = C.friction_2d(z, v, u, fn, KT, DT, MU)
        return jnp.sum(ft) + jnp.sum(du)

    for z in (-1e-4, 0.0, 1e-4):
        g = jax.grad(total, argnums=(0, 1, 2))(z, jnp.zeros(2), jnp.zeros(2))
        assert all(bool(jnp.all(jnp.isfinite(x))) for x in g), (z, g)


def test_1d_law_equals_2d_law_along_a_line():
    z = 2e-4
    for v, u in ((0.3, 1e-6), (-1e-4, 2e-8), (0.0, 0.0)):
        fn = _fn(z)
        f1, d1 = C.friction_1d(z, v, u, fn, KT, DT, MU)
        f2, d2 = C.friction_2d(z, jnp.array([v, 0.0]), jnp.array([u, 0.0]), fn, KT, DT, MU)
        assert float(f1) == pytest.approx(float(f2[0]), rel=1e-12, abs=1e-15)
        assert float(d1) == pytest.approx(float(d2[0]), rel=1e-12, abs=1e-15)


def test_contact_params_defaults_follow_2_27_and_2_28():
    p = C.contact_params(8.5e6, 3.1e5, 0.4)
    assert float(p.kt) == pytest.approx(12.75e6) and p.dt == 3.1e5 and p.mu == 0.4


def test_planar_contact_batched():
    p = C.contact_params(KN, DN, MU)
    z = jnp.array([-1e-4, 0.0, 1e-4, 2e-4])
    fn, ft, du = C.ground_contact_planar(p, z, jnp.zeros(4), jnp.full(4, 0.1), jnp.zeros(4))
    assert fn.shape == ft.shape == du.shape == (4,)
    assert bool(jnp.all(jnp.abs(ft) <= MU * fn + 1e-12))


# ---------------------------------------------------------------------------------------------
# materials
# ---------------------------------------------------------------------------------------------


def test_materials_file_has_the_five_materials_with_sources():
    mats = C.load_materials()
    for name in ("steel", "brass", "cast iron", "cork", "lead"):
        assert name in mats
        assert len(mats[name].source) > 20
        assert mats[name].E > 0 and 0 <= mats[name].nu < 0.5 and mats[name].rho > 0


def test_stiffness_formulas():
    E1, n1, E2, n2 = 200e9, 0.3, 20e6, 0.0
    es = C.effective_modulus(E1, n1, E2, n2)
    assert es == pytest.approx(1.0 / ((1 - n1**2) / E1 + (1 - n2**2) / E2))
    assert C.equivalent_radius(0.01, 0.01) == pytest.approx(0.005)
    assert C.equivalent_radius(0.01) == pytest.approx(0.01)
    assert float(C.hertz_stiffness(es, 0.0165)) == pytest.approx(4 / 3 * es * math.sqrt(0.0165))
    assert float(C.tangential_stiffness(8.5e6)) == pytest.approx(12.75e6)  # the thesis's pair
    mats = C.load_materials()
    kn = C.pair_stiffness(mats["steel"], mats["cork"], 0.0165)
    # cork is so soft that E* is within 0.1 % of cork's own (nu = 0) modulus
    assert kn == pytest.approx(4 / 3 * mats["cork"].E * math.sqrt(0.0165), rel=1e-3)


def test_unknown_material_lists_known_ones():
    with pytest.raises(ConfigError) as exc:
        C.get_material("unobtainium")
    msg = str(exc.value)
    assert "unobtainium" in msg
    for name in ("steel", "brass", "cast iron", "cork", "lead"):
        assert name in msg


def test_bad_materials_file_names_table_and_field(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('[steel]\nE = "hard"\nnu = 0.3\nrho = 7800\nsource = "x"\n')
    with pytest.raises(ConfigError, match=r"\[steel\].*'E'"):
        C.load_materials(p)
    p.write_text("[steel]\nE = 2e11\nnu = 0.3\nrho = 7800\n")
    with pytest.raises(ConfigError, match="source"):
        C.load_materials(p)
    p.write_text('[steel]\nE = 2e11\nnu = 0.6\nrho = 7800\nsource = "x"\n')
    with pytest.raises(ConfigError, match="'nu'"):
        C.load_materials(p)
