/* material.cl: what every material model shares: the lanes' materials, the fields the
 * integrator reads whatever the model (its code, O_r, O_t, ior), the gather of a model's
 * parameter block, the texture blend, and MATERIAL_CASE, the call of one model's local term
 * (one per model, generated into render.cl from tessera/materials/). A model's file,
 * shading/<model>.cl, defines material_<model>_shade(MATERIAL_SHADE_ARGS). */

/* The material of each lane: one load per field when all active lanes share a material
 * (the common case for coherent rays), else one per lane (inactive lanes read the first
 * active lane's). */
typedef struct {
    mask_t ids[TESSERA_PACKET];
    mask_t first;
    int uniform;
} MatLanes;

inline MatLanes material_lanes(vmask mat, vmask active) {
    MatLanes ml;
    mask_t act[TESSERA_PACKET];
    VSTORE(mat, 0, ml.ids);
    VSTORE(active, 0, act);
    ml.first = 0;
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        if (act[l]) {
            ml.first = ml.ids[l];
            break;
        }
    }
    ml.uniform = all((mat == VM(ml.first)) | ~active);
    for (int l = 0; l < TESSERA_PACKET; ++l)
        if (!act[l]) ml.ids[l] = ml.first;
    return ml;
}

/* What the integrator reads of every material. */
typedef struct {
    v3 reflective, transparent;
    vreal ior;
    vmask type; /* MATERIAL_<MODEL> */
} SurfacePacket;

inline SurfacePacket gather_surface(const __global Material* materials, const MatLanes* ml) {
    SurfacePacket s;
    if (ml->uniform) {
        const __global Material* m = &materials[ml->first];
        s.reflective = v3_splat(m->reflective);
        s.transparent = v3_splat(m->transparent);
        s.ior = VR(m->transparent.w);
        s.type = VM((mask_t)m->type);
        return s;
    }
    real f[7][TESSERA_PACKET];
    mask_t t[TESSERA_PACKET];
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        const __global Material* m = &materials[ml->ids[l]];
        f[0][l] = m->reflective.x; f[1][l] = m->reflective.y; f[2][l] = m->reflective.z;
        f[3][l] = m->transparent.x; f[4][l] = m->transparent.y; f[5][l] = m->transparent.z;
        f[6][l] = m->transparent.w;
        t[l] = (mask_t)m->type;
    }
    s.reflective = v3_make(VLOAD(0, f[0]), VLOAD(0, f[1]), VLOAD(0, f[2]));
    s.transparent = v3_make(VLOAD(0, f[3]), VLOAD(0, f[4]), VLOAD(0, f[5]));
    s.ior = VLOAD(0, f[6]);
    s.type = VLOAD(0, t);
    return s;
}

/* Row k of each lane's parameter block: its xyz, and its x alone. */
inline v3 material_param_xyz(const __global Material* materials, const MatLanes* ml, int k) {
    if (ml->uniform) return v3_splat(materials[ml->first].param[k]);
    real x[TESSERA_PACKET], y[TESSERA_PACKET], z[TESSERA_PACKET];
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        float4 r = materials[ml->ids[l]].param[k];
        x[l] = r.x;
        y[l] = r.y;
        z[l] = r.z;
    }
    return v3_make(VLOAD(0, x), VLOAD(0, y), VLOAD(0, z));
}

inline vreal material_param_x(const __global Material* materials, const MatLanes* ml, int k) {
    if (ml->uniform) return VR(materials[ml->first].param[k].x);
    real x[TESSERA_PACKET];
    for (int l = 0; l < TESSERA_PACKET; ++l) x[l] = materials[ml->ids[l]].param[k].x;
    return VLOAD(0, x);
}

#if TESSERA_TEXTURES
/* C' = (1 - b) C + b kd T(u, v) per lane whose material has a texture (Phong's C: kd O_d). */
inline v3 textured_colour(const __global Material* materials, const __global float4* texels,
                          const __global TextureInfo* infos, vmask mat, vmask active, v3 colour,
                          vreal u, vreal v) {
    mask_t ids[TESSERA_PACKET], act[TESSERA_PACKET];
    real us[TESSERA_PACKET], vs[TESSERA_PACKET];
    real dr[TESSERA_PACKET], dg[TESSERA_PACKET], db[TESSERA_PACKET];
    VSTORE(mat, 0, ids);
    VSTORE(active, 0, act);
    VSTORE(u, 0, us);
    VSTORE(v, 0, vs);
    VSTORE(colour.x, 0, dr);
    VSTORE(colour.y, 0, dg);
    VSTORE(colour.z, 0, db);
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        if (!act[l]) continue;
        const __global Material* m = &materials[ids[l]];
        if (m->texture < 0) continue;
        float4 T = texture_lookup(m, texels, infos, us[l], vs[l]);
        real b = m->tex.z, kd = m->tex.w;
        dr[l] = (R(1.0) - b) * dr[l] + b * kd * T.x;
        dg[l] = (R(1.0) - b) * dg[l] + b * kd * T.y;
        db[l] = (R(1.0) - b) * db[l] + b * kd * T.z;
    }
    return v3_make(VLOAD(0, dr), VLOAD(0, dg), VLOAD(0, db));
}
#endif

/* The parameters of every model's material_<model>_shade: the scene, the lanes' materials,
 * the hit, its point, the normal facing V, V, the lanes of this model and the ray counter.
 * It returns the local term of those lanes. */
#define MATERIAL_SHADE_ARGS                                                                  \
    const __constant Params *P, const __global Object *objects,                             \
        const __global Material *materials, const __global Light *lights,                   \
        const __global BVHNode *nodes, const __global uint *order,                          \
        const __global float4 *texels, const __global TextureInfo *texinfo,                 \
        const __global float4 *geom, const MatLanes *ml, const Hit *hit, v3 p, v3 N, v3 V,  \
        vmask active, vmask *rays

/* One model's lanes take its local term; in shade_packet (render.cl), whose locals these
 * are: hitm, surf, ml, hit, p, N, V, rays and direct. */
#define MATERIAL_CASE(CODE, name)                                                            \
    {                                                                                        \
        vmask mine = hitm & (surf.type == VM(CODE));                                         \
        if (any(mine))                                                                       \
            direct = v3_select(direct,                                                       \
                               material_##name##_shade(P, objects, materials, lights, nodes, \
                                                       order, texels, texinfo, geom, &ml,   \
                                                       &hit, p, N, V, mine, rays),          \
                               mine);                                                        \
    }
