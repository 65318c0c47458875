/* phong.cl: the spec's local illumination for a packet,
 *   I_local = ka O_a I_a + sum_m S_m f_att I_m (kd O_d max(0, N.L) + ks O_s max(0, R.V)^n),
 * with N facing V, the specular term zero where N.L <= 0, and shadow rays only towards
 * lights in front of the surface (N.L > 0: a light behind contributes nothing anyway).
 * The host folded ka, kd, ks and I_a into the material table. */

/* The material fields of each lane, gathered from the table (one load when all active
 * lanes share a material, the common case for coherent rays). */
typedef struct {
    v3 ambient, diffuse, specular, reflective, transparent;
    vreal shininess, ior;
} MatPacket;

inline MatPacket gather_material(const __global Material* materials, vmask mat, vmask active) {
    MatPacket mp;
    mask_t ids[TESSERA_PACKET];
    VSTORE(mat, 0, ids);
    mask_t first = 0;
    mask_t act[TESSERA_PACKET];
    VSTORE(active, 0, act);
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        if (act[l]) {
            first = ids[l];
            break;
        }
    }
    if (all((mat == VM(first)) | ~active)) {
        const __global Material* m = &materials[first];
        mp.ambient = v3_splat(m->ambient);
        mp.diffuse = v3_splat(m->diffuse);
        mp.specular = v3_splat(m->specular);
        mp.reflective = v3_splat(m->reflective);
        mp.transparent = v3_splat(m->transparent);
        mp.shininess = VR(m->diffuse.w);
        mp.ior = VR(m->specular.w);
        return mp;
    }
    real f[17][TESSERA_PACKET];
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        const __global Material* m = &materials[act[l] ? ids[l] : first];
        f[0][l] = m->ambient.x; f[1][l] = m->ambient.y; f[2][l] = m->ambient.z;
        f[3][l] = m->diffuse.x; f[4][l] = m->diffuse.y; f[5][l] = m->diffuse.z;
        f[6][l] = m->specular.x; f[7][l] = m->specular.y; f[8][l] = m->specular.z;
        f[9][l] = m->reflective.x; f[10][l] = m->reflective.y; f[11][l] = m->reflective.z;
        f[12][l] = m->transparent.x; f[13][l] = m->transparent.y; f[14][l] = m->transparent.z;
        f[15][l] = m->diffuse.w; f[16][l] = m->specular.w;
    }
    mp.ambient = v3_make(VLOAD(0, f[0]), VLOAD(0, f[1]), VLOAD(0, f[2]));
    mp.diffuse = v3_make(VLOAD(0, f[3]), VLOAD(0, f[4]), VLOAD(0, f[5]));
    mp.specular = v3_make(VLOAD(0, f[6]), VLOAD(0, f[7]), VLOAD(0, f[8]));
    mp.reflective = v3_make(VLOAD(0, f[9]), VLOAD(0, f[10]), VLOAD(0, f[11]));
    mp.transparent = v3_make(VLOAD(0, f[12]), VLOAD(0, f[13]), VLOAD(0, f[14]));
    mp.shininess = VLOAD(0, f[15]);
    mp.ior = VLOAD(0, f[16]);
    return mp;
}

#if TESSERA_TEXTURES
/* O_d' = (1 - b) O_d + b kd T(u, v) per lane whose material has a texture. */
inline v3 textured_diffuse(const __global Material* materials, const __global float4* texels,
                           const __global TextureInfo* infos, vmask mat, vmask active, v3 diffuse,
                           vreal u, vreal v) {
    mask_t ids[TESSERA_PACKET], act[TESSERA_PACKET];
    real us[TESSERA_PACKET], vs[TESSERA_PACKET];
    real dr[TESSERA_PACKET], dg[TESSERA_PACKET], db[TESSERA_PACKET];
    VSTORE(mat, 0, ids);
    VSTORE(active, 0, act);
    VSTORE(u, 0, us);
    VSTORE(v, 0, vs);
    VSTORE(diffuse.x, 0, dr);
    VSTORE(diffuse.y, 0, dg);
    VSTORE(diffuse.z, 0, db);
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

inline v3 shade_local(const __constant Params* P, const __global Object* objects,
                      const __global BVHNode* nodes, const __global uint* order,
                      const __global float4* geom, const __global Light* lights, const MatPacket* m, v3 diffuse, v3 p, v3 N,
                      v3 V, vmask active, vmask* rays) {
    v3 color = m->ambient;
#if TESSERA_SHADOWS
    v3 origin = offset_ray(p, N);
#endif
    for (uint i = 0u; i < P->n_lights; ++i) {
        const __global Light* lt = &lights[i];
        v3 L;
        vreal dist;
        vreal f = light_sample(lt, p, &L, &dist);
        vreal ndotl = v3_dot(N, L);
        vmask lit = active & (ndotl > VR(0.0)) & (f > VR(0.0));
        if (!any(lit)) continue;
#if TESSERA_SHADOWS
        if (P->shadows) {
            *rays -= lit; /* one shadow ray per lit lane (masks are -1) */
            lit &= ~scene_occluded(P, objects, nodes, order, geom, origin, L, dist, lit);
            if (!any(lit)) continue;
        }
#endif
        v3 c = v3_scale(diffuse, ndotl);
#if TESSERA_SPECULAR
        v3 Rm = v3_sub(v3_scale(N, VR(2.0) * ndotl), L);
        /* PoCL's vector pow returns inf for subnormal bases (e.g. pow(1e-308, 32) in
         * double16): lift the base to the smallest normal value, which changes no result
         * that is not already ~0 (and keeps max(0, R.V)^0 = 1). */
        vreal rv = fmax(VR(REAL_TINY), v3_dot(Rm, V));
        c = v3_add(c, v3_scale(m->specular, pow(rv, m->shininess)));
#endif
        vreal s = select(VR(0.0), f, lit);
        color = v3_add(color, v3_mul(v3_splat(lt->color), v3_scale(c, s)));
    }
    return color;
}
