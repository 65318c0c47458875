"""Closed-form checks of the reference renderer's camera, shading and recursion.

Each expected value is computed by hand from docs/scene-format.md in the test (or
in the comment beside it), never from an earlier output of the renderer.
Tolerance 1e-12 on O(1) radiance unless stated: the reference is float64 and
the constructions are exact up to a few rounding steps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tessera.reference import (
    attenuation,
    camera_rays,
    reflect,
    refract,
    render_reference,
    sample_offsets,
    spot_factor,
    trace_rays,
)
from tessera.scene import parse_scene

TOL = 1e-12


def make(
    objects, *, lights=(), ambient=(0, 0, 0), image=None, camera=None, materials=None, **extra
):
    data = {
        "camera": camera or {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
        "image": {"width": 8, "height": 6, **(image or {})},
        "ambient": list(ambient),
        "lights": list(lights),
        "objects": list(objects),
        **extra,
    }
    if materials:
        data["materials"] = materials
    return parse_scene(data)


def ray(scene, o, d):
    return trace_rays(scene, [o], [d])[0]


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


# --------------------------------------------------------------------------- camera


def test_camera_rays_follow_the_spec_formula():
    # fov 90 (h = 1), square 2x2, eye at 0 looking down -z: u = +x, v = +y.
    sc = make([], camera={"eye": [0, 0, 0], "look_at": [0, 0, -1], "fov_y": 90})
    o, d = camera_rays(sc, 2, 2, [0.5, 1.5, 0.5], [0.5, 0.5, 1.5])
    # Pixel (0,0) centre: px = (2*0.5/2 - 1) = -0.5, py = (1 - 2*0.5/2) = +0.5 (row 0 on top).
    np.testing.assert_allclose(d[0], unit((-0.5, 0.5, -1)), atol=TOL)
    np.testing.assert_allclose(d[1], unit((0.5, 0.5, -1)), atol=TOL)
    np.testing.assert_allclose(d[2], unit((-0.5, -0.5, -1)), atol=TOL)
    np.testing.assert_allclose(o, 0.0)


def test_camera_aspect_and_frame():
    # 4x2 image (a = 2), fov 60: h = tan 30. Eye (1,2,3) looking along +x, up +y:
    # w = +x, u = w x up = +z, v = u x w = +y.
    sc = make([], camera={"eye": [1, 2, 3], "look_at": [5, 2, 3], "fov_y": 60})
    _, d = camera_rays(sc, 4, 2, [0.5], [1.5])
    h = math.tan(math.radians(30))
    px = (2 * 0.5 / 4 - 1) * h * 2
    py = (1 - 2 * 1.5 / 2) * h
    np.testing.assert_allclose(d[0], unit((1, py, px)), atol=TOL)


def test_sample_offsets_grid():
    sx, sy = sample_offsets(9)
    assert sorted(set(np.round(sx, 12))) == pytest.approx([1 / 6, 0.5, 5 / 6])
    assert len(sx) == 9 and len(set(zip(sx, sy, strict=True))) == 9
    with pytest.raises(ValueError):
        sample_offsets(8)


def test_supersampling_averages_coverage():
    # One pixel, fov 90: samples at px, py in {-0.5, 0.5} (n=2) or {-2/3, 0, 2/3} (n=3).
    # A box covering x >= 0.1 at z in [-20, -1] (ambient colour 1) is hit by the samples
    # with px > 0.1: 2 of 4, 3 of 9, none of 1.
    sc = make(
        [
            {
                "type": "box",
                "min": [0.1, -50, -20],
                "max": [50, 50, -1],
                "material": {"diffuse": [1, 1, 1]},
            }
        ],
        ambient=(1, 1, 1),
        camera={"eye": [0, 0, 0], "look_at": [0, 0, -1], "fov_y": 90},
        image={"width": 1, "height": 1},
    )
    assert render_reference(sc, samples=4)[0, 0, 0] == pytest.approx(0.5, abs=TOL)
    assert render_reference(sc, samples=9)[0, 0, 0] == pytest.approx(1 / 3, abs=TOL)
    assert render_reference(sc, samples=1)[0, 0, 0] == 0.0


def test_size_override_and_background():
    sc = make([], image={"background": [0.25, 0.5, 2.0]})
    img = render_reference(sc, width=5, height=3)
    assert img.shape == (3, 5, 3) and img.dtype == np.float64
    np.testing.assert_array_equal(img, np.broadcast_to([0.25, 0.5, 2.0], (3, 5, 3)))


# --------------------------------------------------------------------------- local shading


def test_diffuse_sphere_directional_light_whole_image():
    """Every pixel of a diffuse + specular sphere under a directional light, computed here."""
    ka, kd, ks = 0.5, 0.7, 0.3
    od, oa, os_, n_exp = (
        np.array([0.8, 0.4, 0.2]),
        np.array([0.1, 0.2, 0.3]),
        np.array([0.5, 0.6, 0.7]),
        7.0,
    )
    ia, il = np.array([0.2, 0.3, 0.4]), np.array([0.9, 0.8, 1.1])
    ldir = np.array([-1.0, -2.0, -1.5])
    W, H = 13, 9
    sc = make(
        [
            {
                "type": "sphere",
                "center": [0.2, -0.1, 0],
                "radius": 1.1,
                "material": {
                    "diffuse": od.tolist(),
                    "ambient": oa.tolist(),
                    "specular": os_.tolist(),
                    "shininess": n_exp,
                },
            }
        ],
        lights=[{"type": "directional", "direction": ldir.tolist(), "color": il.tolist()}],
        ambient=ia,
        coefficients={"ka": ka, "kd": kd, "ks": ks},
        image={"width": W, "height": H, "background": [0.01, 0.02, 0.03]},
        camera={"eye": [0.3, 0.4, 5], "look_at": [0, 0, 0], "fov_y": 40},
    )
    img = render_reference(sc)
    # Hand computation: spec camera, geometric sphere hit, Phong terms.
    eye = np.array([0.3, 0.4, 5.0])
    w = unit(-eye)
    u = unit(np.cross(w, (0, 1, 0)))
    v = np.cross(u, w)
    h = math.tan(math.radians(20))
    c = np.array([0.2, -0.1, 0.0])
    L = unit(-ldir)
    hits = 0
    for y in range(H):
        for x in range(W):
            px = (2 * (x + 0.5) / W - 1) * h * W / H
            py = (1 - 2 * (y + 0.5) / H) * h
            d = unit(w + px * u + py * v)
            f = eye - c
            b = f @ d
            disc = b * b - (f @ f - 1.1**2)
            if disc < 0:
                np.testing.assert_allclose(img[y, x], [0.01, 0.02, 0.03], atol=TOL)
                continue
            hits += 1
            t = -b - math.sqrt(disc)
            N = unit(eye + t * d - c)
            V = -d
            nl = N @ L
            expect = ka * oa * ia
            if nl > 0:  # the sphere is convex: nothing shadows a point facing the light
                R = 2 * nl * N - L
                expect = expect + il * (kd * od * nl + ks * os_ * max(0.0, R @ V) ** n_exp)
            np.testing.assert_allclose(img[y, x], expect, atol=1e-10)
    assert 20 < hits < W * H


def test_centre_pixel_by_hand_numbers():
    # 3x3, centre ray straight down -z onto a unit sphere: N = V = (0,0,1). Directional light
    # travelling (0,0,-1): L = N, N.L = 1, R = N, R.V = 1:
    # I = 1*0.2*0.5 + 1.0*(0.6*1 + 0.4*1) = 0.1 + 1.0 = 1.1 (per channel, unclamped).
    sc = make(
        [
            {
                "type": "sphere",
                "material": {
                    "diffuse": [0.6, 0.6, 0.6],
                    "ambient": [0.2, 0.2, 0.2],
                    "specular": [0.4, 0.4, 0.4],
                    "shininess": 50,
                },
            }
        ],
        lights=[{"type": "directional", "direction": [0, 0, -1], "color": [1, 1, 1]}],
        ambient=(0.5, 0.5, 0.5),
        image={"width": 3, "height": 3},
    )
    np.testing.assert_allclose(render_reference(sc)[1, 1], [1.1, 1.1, 1.1], atol=TOL)


PLANE_EYE = (3.0, 1.0, 0.0)  # rays from here to the origin hit the floor y = 0 at (0, 0, 0)


def floor(material=None):
    return {
        "type": "plane",
        "material": material or {"diffuse": [0.5, 0.5, 0.5], "ambient": [0.1, 0.1, 0.1]},
    }


def test_specular_closed_form_and_coefficients():
    # Floor point at the origin seen from V = (1,1,0)/sqrt2; light straight above: L = N = +y,
    # R = +y, R.V = 1/sqrt2, spec = (1/sqrt2)^10 = 1/32.
    # I = ka*Oa*Ia + kd*Od*1*I + ks*Os*(1/32)*I with ka=.5, kd=.7, ks=.3, Ia = .4, I = 2:
    #   = .5*.1*.4 + 2*(.7*.5 + .3*.8/32) = 0.02 + 2*(0.35 + 0.0075) = 0.735
    sc = make(
        [
            floor(
                {
                    "diffuse": [0.5, 0.5, 0.5],
                    "ambient": [0.1, 0.1, 0.1],
                    "specular": [0.8, 0.8, 0.8],
                    "shininess": 10,
                }
            )
        ],
        lights=[
            {"type": "point", "position": [0, 4, 0], "color": [2, 2, 2], "attenuation": [1, 0, 0]}
        ],
        ambient=(0.4, 0.4, 0.4),
        coefficients={"ka": 0.5, "kd": 0.7, "ks": 0.3},
    )
    np.testing.assert_allclose(ray(sc, (2, 2, 0), (-1, -1, 0)), 0.735, atol=TOL)


def test_no_specular_where_light_is_behind():
    # Light below the floor at (10,-1,0): N.L = -1/sqrt(101) < 0 while R.V > 0 for
    # V = (-1,1,0)/sqrt2. The spec zeroes the whole light term: only the ambient 0.1 * 1.
    sc = make(
        [
            floor(
                {
                    "diffuse": [0.5, 0.5, 0.5],
                    "ambient": [0.1, 0.1, 0.1],
                    "specular": [1, 1, 1],
                    "shininess": 1,
                }
            )
        ],
        lights=[{"type": "point", "position": [10, -1, 0], "color": [1, 1, 1]}],
        ambient=(1, 1, 1),
        image={"shadows": False},
    )
    np.testing.assert_allclose(ray(sc, (-2, 2, 0), (1, -1, 0)), 0.1, atol=TOL)


def test_normal_turned_to_face_viewer():
    # The floor seen from below: N is turned to -y, a light below lights it fully.
    sc = make([floor()], lights=[{"type": "point", "position": [0, -4, 0], "color": [1, 1, 1]}])
    np.testing.assert_allclose(ray(sc, (3, -1, 0), (-3, 1, 0)), 0.5, atol=TOL)
    # ...and a light above does not light the underside.
    sc = make([floor()], lights=[{"type": "point", "position": [0, 4, 0], "color": [1, 1, 1]}])
    np.testing.assert_allclose(ray(sc, (3, -1, 0), (-3, 1, 0)), 0.0, atol=TOL)


@pytest.mark.parametrize(
    "coeffs, f_exp",
    [
        ((0, 0, 1), 1 / 16),  # 1 / d^2 at d = 4
        ((1, 0.5, 0.25), 1 / 7),  # 1 / (1 + 2 + 4)
        ((0.5, 0, 0), 1.0),  # 1 / 0.5 = 2, clamped to 1
        ((0, 0, 0), 1.0),  # zero denominator: 1
        ((0, 0.125, 0), 1.0),  # 1 / 0.5 -> 1
    ],
)
def test_point_light_attenuation(coeffs, f_exp):
    # Floor point (0,0,0), light 4 above: N.L = 1, I = kd*Od*f = 0.5 f.
    sc = make(
        [floor({"diffuse": [0.5, 0.5, 0.5], "ambient": [0, 0, 0]})],
        lights=[
            {
                "type": "point",
                "position": [0, 4, 0],
                "color": [1, 1, 1],
                "attenuation": list(coeffs),
            }
        ],
    )
    np.testing.assert_allclose(ray(sc, PLANE_EYE, (-3, -1, 0)), 0.5 * f_exp, atol=TOL)
    np.testing.assert_allclose(attenuation(coeffs, np.array([4.0])), [f_exp], atol=TOL)


def spot_scene(penumbra):
    return make(
        [floor({"diffuse": [1, 1, 1], "ambient": [0, 0, 0]})],
        lights=[
            {
                "type": "spot",
                "position": [0, 5, 0],
                "direction": [0, -1, 0],
                "color": [1, 1, 1],
                "angle": 30,
                "penumbra": penumbra,
            }
        ],
    )


@pytest.mark.parametrize(
    "x_deg, factor",
    [
        (15.0, 1.0),  # inside inner = 20
        (22.0, 1 - (3 * 0.2**2 - 2 * 0.2**3)),  # u = 0.2: 0.896
        (25.0, 0.5),  # u = 0.5: 1 - (0.75 - 0.25)
        (29.0, 1 - (3 * 0.9**2 - 2 * 0.9**3)),  # u = 0.9: 0.028
        (35.0, 0.0),  # outside the angle
    ],
)
def test_spot_falloff(x_deg, factor):
    # Floor point at distance r = 5 tan x from the foot of the light: the angle to the axis
    # is x, N.L = cos x; f_att = 1. I = 1 * cos(x) * factor.
    r = 5 * math.tan(math.radians(x_deg))
    got = ray(spot_scene(10), (r, 1, 0.5), (0, -1, -0.5))
    np.testing.assert_allclose(got, math.cos(math.radians(x_deg)) * factor, atol=1e-12)


def test_spot_hard_edge_and_helper():
    assert ray(spot_scene(0), (5 * math.tan(math.radians(29.9)), 1, 0.5), (0, -1, -0.5))[0] > 0.8
    assert ray(spot_scene(0), (5 * math.tan(math.radians(30.1)), 1, 0.5), (0, -1, -0.5))[0] == 0.0
    # The helper directly: 25 deg off the axis, angle 30, penumbra 10 -> 0.5.
    to_p = np.array([[math.sin(math.radians(25)), -math.cos(math.radians(25)), 0]])
    np.testing.assert_allclose(spot_factor((0, -1, 0), to_p, 30, 10), [0.5], atol=1e-12)


# --------------------------------------------------------------------------- shadows


def shadow_scene(light, *, shadows=True, blocker=None):
    blocker = blocker or {"type": "sphere", "center": [0, 2, 0], "radius": 0.5}
    return make([floor(), blocker], lights=[light], ambient=(1, 1, 1), image={"shadows": shadows})


POINT_ABOVE = {"type": "point", "position": [0, 4, 0], "color": [1, 1, 1]}


def test_shadow_present_and_absent():
    # Lit: 0.1 ambient + 0.5 * N.L(=1); shadowed: ambient only.
    assert ray(shadow_scene(POINT_ABOVE), PLANE_EYE, (-3, -1, 0)) == pytest.approx(
        [0.1] * 3, abs=TOL
    )
    assert ray(shadow_scene(POINT_ABOVE, shadows=False), PLANE_EYE, (-3, -1, 0)) == pytest.approx(
        [0.6] * 3, abs=TOL
    )
    # A light between the floor and the blocker: only objects closer than the light shadow.
    below = {"type": "point", "position": [0, 1, 0], "color": [1, 1, 1]}
    assert ray(shadow_scene(below), PLANE_EYE, (-3, -1, 0)) == pytest.approx([0.6] * 3, abs=TOL)
    # A directional light: any object along the ray shadows (light travelling -y).
    sun = {"type": "directional", "direction": [0, -1, 0], "color": [1, 1, 1]}
    assert ray(shadow_scene(sun), PLANE_EYE, (-3, -1, 0)) == pytest.approx([0.1] * 3, abs=TOL)
    # A glass blocker still casts an opaque shadow.
    glass = {
        "type": "sphere",
        "center": [0, 2, 0],
        "radius": 0.5,
        "material": {"diffuse": [0, 0, 0], "transparent": [1, 1, 1], "ior": 1.5},
    }
    assert ray(shadow_scene(POINT_ABOVE, blocker=glass), PLANE_EYE, (-3, -1, 0)) == pytest.approx(
        [0.1] * 3, abs=TOL
    )


def test_no_self_shadow_on_curved_surface():
    # Top of a unit sphere under a light straight above: N.L = 1, nothing in between.
    sc = make(
        [{"type": "sphere", "material": {"diffuse": [1, 1, 1], "ambient": [0, 0, 0]}}],
        lights=[{"type": "point", "position": [0, 10, 0], "color": [1, 1, 1]}],
    )
    np.testing.assert_allclose(ray(sc, (0, 5, 0.0), (0, -1, 0)), 1.0, atol=TOL)


# --------------------------------------------------------------------------- recursion


def mirror_pair(r, a, depth, clamp=False):
    # Two parallel mirrors z = 0 and z = 10, each with local colour a (ambient) and
    # reflective r; a ray between them along -z bounces until max_depth.
    mat = {"diffuse": [0, 0, 0], "ambient": [a, a, a], "reflective": [r, r, r]}
    return make(
        [
            {"type": "plane", "normal": [0, 0, 1], "material": mat},
            {"type": "plane", "point": [0, 0, 10], "normal": [0, 0, -1], "material": mat},
        ],
        ambient=(1, 1, 1),
        image={"max_depth": depth, "clamp_bounces": clamp},
    )


@pytest.mark.parametrize("depth", [0, 1, 3, 6])
def test_recursion_depth_geometric_series(depth):
    # I = a (1 + r + ... + r^depth): a ray of depth d reflects only while d < max_depth.
    expect = 0.1 * sum(0.5**k for k in range(depth + 1))
    np.testing.assert_allclose(
        ray(mirror_pair(0.5, 0.1, depth), (0, 0, 5), (0, 0, -1)), expect, atol=TOL
    )


def test_clamp_bounces():
    # a = 2, r = 0.5, max_depth 2. Unclamped: I2 = 2, I1 = 2 + 1 = 3, I0 = 2 + 1.5 = 3.5.
    # Clamped: I2 -> 1, I1 = 2.5 -> 1, I0 = 2 + 0.5 = 2.5 (the primary ray is not clamped).
    np.testing.assert_allclose(ray(mirror_pair(0.5, 2.0, 2), (0, 0, 5), (0, 0, -1)), 3.5, atol=TOL)
    np.testing.assert_allclose(
        ray(mirror_pair(0.5, 2.0, 2, clamp=True), (0, 0, 5), (0, 0, -1)), 2.5, atol=TOL
    )


def test_mirror_reflects_known_colour():
    # Mirror z = 0 (reflective (0.5, 0.25, 1), no local colour). A ray from (0,0,5) along
    # (0.6,0,-0.8) meets it at (3.75,0,0) and leaves along (0.6,0,0.8), reaching z = 10 at
    # x = 11.25, where a small sphere of ambient colour (0.2,0.4,0.6) sits. Result: Or * C.
    sc = make(
        [
            {
                "type": "plane",
                "normal": [0, 0, 1],
                "material": {"diffuse": [0, 0, 0], "reflective": [0.5, 0.25, 1]},
            },
            {
                "type": "sphere",
                "center": [11.25, 0, 10],
                "radius": 0.3,
                "material": {"diffuse": [0, 0, 0], "ambient": [0.2, 0.4, 0.6]},
            },
        ],
        ambient=(1, 1, 1),
        image={"background": [0, 0, 0]},
    )
    np.testing.assert_allclose(ray(sc, (0, 0, 5), (0.6, 0, -0.8)), [0.1, 0.1, 0.6], atol=TOL)
    # A wrong reflection direction would miss the small sphere; check it is really needed:
    np.testing.assert_allclose(ray(sc, (0, 0, 5), (0.7, 0, -0.8)), [0, 0, 0], atol=TOL)


GLASS = {
    "diffuse": [0, 0, 0],
    "ambient": [0.3, 0.3, 0.3],
    "transparent": [0.5, 0.5, 0.5],
    "ior": 1.5,
}


def test_total_internal_reflection_in_glass_box():
    # Inside the box [-1,1]^3 from (0,0,-0.9) along (0.5,0,sqrt3/2): meets x = 1 at t = 2
    # (z = 0.832) at 60 deg incidence; 1.5 sin 60 = 1.30 > 1: TIR. The replacement ray
    # (reflected, weight O_t) meets the z = 1 face at depth 1 = max_depth: local A = 0.3.
    # I = A + 0.5 A = 0.45. Refraction instead would reach the background (0, 0, 1).
    sc = make(
        [{"type": "box", "material": GLASS}],
        ambient=(1, 1, 1),
        image={"max_depth": 1, "background": [0, 0, 1]},
    )
    np.testing.assert_allclose(
        ray(sc, (0, 0, -0.9), (0.5, 0, math.sqrt(3) / 2)), [0.45] * 3, atol=TOL
    )
    # 30 deg incidence on z = 1 from (0,0,0): refracts out (1.5 sin 30 = 0.75): A + 0.5 B.
    np.testing.assert_allclose(
        ray(sc, (0, 0, 0), (0.5, 0, math.sqrt(3) / 2)), [0.3, 0.3, 0.8], atol=TOL
    )


def test_total_internal_reflection_in_glass_sphere():
    # From (0,0.9,0) along +x inside a unit sphere: hit at x = sqrt(0.19), N = (0.436,0.9,0),
    # incidence acos(0.436) = 64 deg > asin(1/1.5) = 41.8 deg: TIR, the reflected ray stays
    # inside and meets the sphere again at depth 1: I = 0.3 + 0.5*0.3.
    sc = make(
        [{"type": "sphere", "material": GLASS}],
        ambient=(1, 1, 1),
        image={"max_depth": 1, "background": [0, 0, 1]},
    )
    np.testing.assert_allclose(ray(sc, (0, 0.9, 0), (1, 0, 0)), [0.45] * 3, atol=TOL)
    # Entering from outside (eta = 1/1.5) never has TIR: the refracted ray meets the far side.
    np.testing.assert_allclose(ray(sc, (0, 0.9, -5), (0, 0, 1)), [0.45] * 3, atol=TOL)


def test_refraction_through_slab_displaces_ray():
    # Glass slab y in [-1, 0]. From (0,1,0) along (1,-1,0)/sqrt2 the ray enters at (1,0,0),
    # bends to sin t = sin45/1.5 (tan t = 0.5345), leaves the bottom at x = 1 + tan t, and
    # goes on parallel to the incident ray, passing (2 + tan t + 1, -3). A small target
    # there (ambient colour T) is seen through the glass (O_t = 1, no local colour);
    # an unbent ray would pass x = 4 at y = -3 and miss it.
    sin_t = math.sin(math.radians(45)) / 1.5
    tan_t = sin_t / math.sqrt(1 - sin_t**2)
    sc = make(
        [
            {
                "type": "box",
                "min": [-10, -1, -10],
                "max": [10, 0, 10],
                "material": {
                    "diffuse": [0, 0, 0],
                    "ambient": [0, 0, 0],
                    "transparent": [1, 1, 1],
                    "ior": 1.5,
                },
            },
            {
                "type": "sphere",
                "center": [3 + tan_t, -3, 0],
                "radius": 0.1,
                "material": {"diffuse": [0, 0, 0], "ambient": [0.25, 0.5, 0.75]},
            },
        ],
        ambient=(1, 1, 1),
        image={"max_depth": 2},
    )
    np.testing.assert_allclose(ray(sc, (0, 1, 0), (1, -1, 0)), [0.25, 0.5, 0.75], atol=TOL)


def test_thin_sheets_do_not_bend():
    # An open glass cylinder and a glass plane (ior 2) let the ray go straight on.
    target = {
        "type": "sphere",
        "center": [3, -3, 0],
        "radius": 0.05,
        "material": {"diffuse": [0, 0, 0], "ambient": [0.25, 0.5, 0.75]},
    }
    sheet = {"diffuse": [0, 0, 0], "ambient": [0, 0, 0], "transparent": [1, 1, 1], "ior": 2}
    sc = make(
        [{"type": "plane", "material": sheet}, target], ambient=(1, 1, 1), image={"max_depth": 1}
    )
    np.testing.assert_allclose(ray(sc, (-1, 1, 0), (1, -1, 0)), [0.25, 0.5, 0.75], atol=TOL)
    sc = make(
        [{"type": "cylinder", "capped": False, "material": sheet}, target],
        ambient=(1, 1, 1),
        image={"max_depth": 2},
    )
    np.testing.assert_allclose(ray(sc, (-3, 3, 0), (1, -1, 0)), [0.25, 0.5, 0.75], atol=TOL)


def test_shading_helpers():
    d = unit((1, -1, 0))[None]
    n = np.array([[0.0, 1.0, 0.0]])
    np.testing.assert_allclose(reflect(d, n), [unit((1, 1, 0))], atol=TOL)
    t, tir = refract(d, n, np.array([1 / 1.5]))
    assert not tir[0]
    sin_t = math.sin(math.radians(45)) / 1.5
    np.testing.assert_allclose(t, [(sin_t, -math.sqrt(1 - sin_t**2), 0)], atol=TOL)
    t, tir = refract(d, n, np.array([1.5]))  # 1.5 sin45 > 1
    assert tir[0]
    np.testing.assert_allclose(t, [unit((1, 1, 0))], atol=TOL)


# --------------------------------------------------------------------------- materials


def test_default_named_and_inline_materials():
    # No lights, I_a = (0.5, 0.5, 0.5), ka = 2: I = 2 * O_a * 0.5 = O_a.
    def pixel(mat, materials=None):
        obj = {"type": "sphere"}
        if mat is not None:
            obj["material"] = mat
        sc = make([obj], ambient=(0.5, 0.5, 0.5), coefficients={"ka": 2}, materials=materials)
        return ray(sc, (0, 0, 5), (0, 0, -1))

    np.testing.assert_allclose(pixel(None), [0.8] * 3, atol=TOL)  # default: ambient = diffuse 0.8
    np.testing.assert_allclose(pixel({"diffuse": [0.2, 0.4, 0.6]}), [0.2, 0.4, 0.6], atol=TOL)
    np.testing.assert_allclose(
        pixel({"diffuse": [0.2, 0.4, 0.6], "ambient": [0.1, 0, 0]}), [0.1, 0, 0], atol=TOL
    )
    np.testing.assert_allclose(
        pixel("m", {"m": {"diffuse": [0.3, 0.2, 0.1]}}), [0.3, 0.2, 0.1], atol=TOL
    )


def test_group_children_do_not_inherit_materials():
    sc = make([{"type": "group", "children": [{"type": "sphere"}]}], ambient=(1, 1, 1))
    np.testing.assert_allclose(ray(sc, (0, 0, 5), (0, 0, -1)), [0.8] * 3, atol=TOL)


# --------------------------------------------------------------------------- whole images


def busy_scene(width=320, height=240, depth=5):
    """Ten objects of every kind, three light kinds, mirrors and glass."""
    m = {
        "red": {"diffuse": [0.8, 0.1, 0.1], "specular": [0.5, 0.5, 0.5], "shininess": 40},
        "mirror": {"diffuse": [0.05, 0.05, 0.05], "reflective": [0.9, 0.9, 0.9]},
        "glass": {
            "diffuse": [0, 0, 0],
            "transparent": [0.9, 0.9, 0.9],
            "reflective": [0.1, 0.1, 0.1],
            "ior": 1.5,
        },
        "floor": {"diffuse": [0.6, 0.6, 0.6], "reflective": [0.3, 0.3, 0.3]},
    }
    objs = [
        {"type": "plane", "material": "floor"},
        {"type": "sphere", "center": [-2, 1, 0], "material": "red"},
        {"type": "sphere", "center": [0, 1, -1], "material": "mirror"},
        {"type": "sphere", "center": [1.8, 0.7, 1], "radius": 0.7, "material": "glass"},
        {
            "type": "box",
            "min": [-0.5, 0, -0.5],
            "max": [0.5, 1, 0.5],
            "material": "glass",
            "transform": [
                {"rotate": {"axis": [0, 1, 0], "angle": 30}},
                {"translate": [2.5, 0, -2]},
            ],
        },
        {
            "type": "cylinder",
            "radius": 0.5,
            "y0": 0,
            "y1": 1.5,
            "material": "red",
            "transform": [{"translate": [-3, 0, -2.5]}],
        },
        {
            "type": "cylinder",
            "radius": 0.4,
            "y0": 0,
            "y1": 1,
            "capped": False,
            "material": "glass",
            "transform": [{"translate": [-1, 0, 2]}],
        },
        {
            "type": "cone",
            "radius": 0.5,
            "y0": 0,
            "y1": 1.2,
            "material": "mirror",
            "transform": [{"translate": [1, 0, 2.5]}],
        },
        {
            "type": "cone",
            "radius": 0.3,
            "y0": 0,
            "y1": 0.8,
            "capped": False,
            "material": "red",
            "transform": [{"translate": [-0.5, 0, 3]}],
        },
        {
            "type": "group",
            "transform": [{"translate": [0, 2.5, -3]}],
            "children": [
                {
                    "type": "sphere",
                    "radius": 0.4,
                    "transform": [{"scale": [2, 1, 1]}],
                    "material": "glass",
                }
            ],
        },
    ]
    return parse_scene(
        {
            "camera": {"eye": [0, 2, 7], "look_at": [0, 1, 0]},
            "image": {
                "width": width,
                "height": height,
                "max_depth": depth,
                "background": [0.05, 0.05, 0.1],
            },
            "ambient": [0.1, 0.1, 0.1],
            "lights": [
                {
                    "type": "point",
                    "position": [5, 8, 5],
                    "color": [0.8, 0.8, 0.8],
                    "attenuation": [1, 0, 0.005],
                },
                {"type": "directional", "direction": [-1, -1, -1], "color": [0.2, 0.2, 0.2]},
                {
                    "type": "spot",
                    "position": [0, 6, 2],
                    "direction": [0, -1, -0.3],
                    "color": [0.5, 0.5, 0.5],
                    "angle": 40,
                    "penumbra": 10,
                },
            ],
            "materials": m,
            "objects": objs,
        }
    )


def test_busy_scene_finite():
    # (its speed, ~1-2 s on 2 cores, is not asserted: a shared machine's load is no test)
    sc = busy_scene()
    img = render_reference(sc)
    assert img.shape == (240, 320, 3)
    assert np.isfinite(img).all() and (img >= 0).all()
    assert img.max() > 0.3  # something is lit


def test_no_nan_with_supersampling_and_clamp():
    sc = busy_scene(40, 30, depth=8)
    sc = sc.model_copy(
        update={"image": sc.image.model_copy(update={"clamp_bounces": True, "samples": 4})}
    )
    img = render_reference(sc)
    assert np.isfinite(img).all() and (img >= 0).all()
