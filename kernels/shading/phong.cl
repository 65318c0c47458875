/* phong.cl: the Phong material (tessera/materials/phong.py), the spec's local illumination
 * for a packet,
 *   I_local = ka O_a I_a + sum_m S_m f_att I_m (kd O_d max(0, N.L) + ks O_s max(0, R.V)^n),
 * with N facing V, the specular term zero where N.L <= 0, and shadow rays only towards
 * lights in front of the surface (N.L > 0: a light behind contributes nothing anyway).
 * Its parameter block, with ka, kd, ks and I_a folded in on the host: param[0] ka O_a I_a,
 * param[1] kd O_d, param[2] ks O_s, param[3].x n. */

inline v3 material_phong_shade(MATERIAL_SHADE_ARGS) {
    v3 color = material_param_xyz(materials, ml, 0);
    v3 diffuse = material_param_xyz(materials, ml, 1);
#if TESSERA_SPECULAR
    v3 specular = material_param_xyz(materials, ml, 2);
    vreal shininess = material_param_x(materials, ml, 3);
#endif
#if TESSERA_TEXTURES
    diffuse = textured_colour(materials, texels, texinfo, hit->mat, active, diffuse, hit->u, hit->v);
#endif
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
        c = v3_add(c, v3_scale(specular, pow(rv, shininess)));
#endif
        vreal s = select(VR(0.0), f, lit);
        color = v3_add(color, v3_mul(v3_splat(lt->color), v3_scale(c, s)));
    }
    return color;
}
