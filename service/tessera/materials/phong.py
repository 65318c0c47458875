"""The Phong material, the scene format's own (a material without ``type``):
``I = ka O_a I_a + sum_m S_m f_att I_m (kd O_d max(0, N.L) + ks O_s max(0, R.V)^n)``,
the texture blended into O_d. Kernel side: ``material_phong_shade`` in
kernels/shading/phong.cl; its parameter block: ``param[0]`` = ka O_a I_a,
``param[1]`` = kd O_d, ``param[2]`` = ks O_s, ``param[3].x`` = n."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field, SerializerFunctionWrapHandler, model_serializer

from ..scene.model_core import Color, MaterialBase, _drop_extension_defaults
from .spec import MaterialModel

AMBIENT, DIFFUSE, SPECULAR, SHININESS = range(4)  # rows of the parameter block


class PhongMaterial(MaterialBase):
    type: Literal["phong"] = Field("phong", description="the material model; Phong by default")
    diffuse: Color = (0.8, 0.8, 0.8)
    ambient: Color | None = Field(None, description="O_a; defaults to diffuse")
    specular: Color = (0.0, 0.0, 0.0)
    shininess: float = Field(32.0, ge=0, description="Phong exponent n")

    @model_serializer(mode="wrap")
    def _serialize(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # The scene format's materials have no "type": a Phong material dumps (and
        # hashes: scene/prepared.canonical_json) without it, whether it was given or not.
        return _drop_extension_defaults(handler(self), {"type": "phong"})


def _ambient_colour(m: PhongMaterial):
    """O_a: ``ambient``, else the untextured diffuse (the texture changes O_d only)."""
    return m.ambient if m.ambient is not None else m.diffuse


def _pack(m: PhongMaterial, rec: np.void, scene) -> None:
    co = scene.coefficients
    ia = np.asarray(scene.ambient, dtype=np.float64)
    rec["param"][AMBIENT, :3] = co.ka * np.asarray(_ambient_colour(m)) * ia
    rec["param"][DIFFUSE, :3] = co.kd * np.asarray(m.diffuse)
    rec["param"][SPECULAR, :3] = co.ks * np.asarray(m.specular)
    rec["param"][SHININESS, 0] = m.shininess


def _local_bound(m: PhongMaterial, rec: np.void, scene, light_sum: float) -> float:
    """ka O_a I_a + sum I (kd max(O_d, texel <= 1) + ks O_s)."""
    co = scene.coefficients
    return max(rec["param"][AMBIENT, :3]) + light_sum * (
        max(co.kd * max(max(m.diffuse), 1.0 if m.texture else 0.0), 0.0) + co.ks * max(m.specular)
    )


def _shade(R, k, p, nf, gf, view, part) -> np.ndarray:
    od = R.textured(k, p, part, R.column(PhongMaterial, "diffuse", lambda m: m.diffuse)[k])
    oa = R.column(PhongMaterial, "phong.ambient", _ambient_colour)[k]
    os_ = R.column(PhongMaterial, "specular", lambda m: m.specular)[k]
    shin = R.column(PhongMaterial, "shininess", lambda m: m.shininess, width=0)[k]

    def term(lit, n_l, nn, ll, vv):
        r = 2 * n_l * nn - ll
        rv = np.maximum(0.0, R.dot(r, vv))
        spec = rv ** shin[lit]
        return R.kd * od[lit] * n_l + R.ks * os_[lit] * spec[:, None]

    color = R.ka * oa * R.ambient
    return color + R.direct(p, nf, gf, view, term)


def _pov(m: PhongMaterial, pov) -> str:
    """POV's pigment (kd O_d over the opacity, O_t as transmit) and finish (ambient as a
    fraction of the pigment, phong and phong_size, reflection)."""
    scene, notes, where = pov.scene, pov.notes, pov.where
    co = scene.coefficients
    od = co.kd * np.asarray(m.diffuse, dtype=np.float64)
    oa = np.asarray(_ambient_colour(m), dtype=np.float64)
    amb_target = co.ka * oa * np.asarray(scene.ambient, dtype=np.float64)
    ot = np.asarray(m.transparent, dtype=np.float64)
    transmit = float(ot.mean())
    if float(ot.max() - ot.min()) > 1e-12:
        notes.append(
            f"{where}: colour-dependent transparent {pov.show(ot)}: transmit {transmit:.6g}"
        )
    opacity = 1.0 - transmit
    if opacity > 1e-12:
        pigment = od / opacity
    else:
        pigment = np.zeros(3)
        if od.max() > 0:
            notes.append(f"{where}: transparent 1 with a non-zero diffuse colour: diffuse lost")
    ambient = np.zeros(3)
    for c in range(3):
        if od[c] > 0:
            ambient[c] = amb_target[c] / od[c]
        elif amb_target[c] > 0:
            notes.append(f"{where}: ambient in channel {c} where kd*O_d is 0: lost in POV")
    os_ = co.ks * np.asarray(m.specular, dtype=np.float64)
    phong = float(os_.mean())
    if float(os_.max() - os_.min()) > 1e-12:
        notes.append(f"{where}: colour-dependent specular {pov.show(os_)}: phong {phong:.6g}")
    if m.texture is not None and pov.textured:
        notes.append(f"{where}: texture {m.texture.image!r} not exported (untextured diffuse)")
    num = pov.num
    pig = f"rgbt <{num(pigment[0])}, {num(pigment[1])}, {num(pigment[2])}, {num(transmit)}>"
    fin = [f"ambient {pov.rgb(ambient)}", "diffuse 1", "brilliance 1", "specular 0"]
    if phong > 0:
        fin.append(f"phong {num(phong)} phong_size {num(m.shininess)}")
    if max(m.reflective) > 0:
        fin.append(f"reflection {{ {pov.rgb(m.reflective)} }}")
    return f"  pigment {{ {pig} }}\n  finish {{ {' '.join(fin)} }}\n"


MODEL = MaterialModel(
    name="phong",
    model_class=PhongMaterial,
    pack=_pack,
    local_bound=_local_bound,
    shade=_shade,
    pov=_pov,
    specular=lambda m: max(m.specular) > 0,
)
