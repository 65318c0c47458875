/* phong.cl: the spec's local illumination,
 *   I_local = ka O_a I_a + sum_m S_m f_att I_m (kd O_d max(0, N.L) + ks O_s max(0, R.V)^n),
 * with N facing V, the specular term zero where N.L <= 0, and shadow rays only towards
 * lights in front of the surface (N.L > 0: a light behind contributes nothing anyway). */

inline real3 shade_local(const __constant Params* P, const __global Object* objects,
                         const __global BVHNode* nodes, const __global uint* order,
                         const __global Light* lights, const __global Material* m, real3 diffuse,
                         real3 p, real3 N, real3 V, uint* rays) {
    real3 color = V3(m->ambient);
#if TESSERA_SHADOWS
    real3 origin = offset_ray(p, N);
#endif
    for (uint i = 0u; i < P->n_lights; ++i) {
        real3 L;
        real dist;
        real3 I = light_sample(&lights[i], p, &L, &dist);
        real ndotl = dot(N, L);
        if (ndotl <= R(0.0) || max3(I) <= R(0.0)) continue;
#if TESSERA_SHADOWS
        *rays += 1u;
        if (scene_occluded(P, objects, nodes, order, origin, L, dist)) continue;
#endif
        real3 c = diffuse * ndotl;
#if TESSERA_SPECULAR
        real3 Rm = R(2.0) * ndotl * N - L;
        real rv = fmax(R(0.0), dot(Rm, V));
        c += V3(m->specular) * pow(rv, (real)m->diffuse.w);
#endif
        color += I * c;
    }
    return color;
}
