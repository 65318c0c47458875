/* render.cl: the integrator (Whitted ray tree on an explicit stack, no recursion) and the
 * __kernel entry points: a tile of pixels, a list of pixels (adaptive refinement) and a
 * layout probe for the host's struct mirror. */

#define TRACE_ARGS                                                                           \
    const __constant Params *P, const __global Object *objects,                             \
        const __global Material *materials, const __global Light *lights,                   \
        const __global BVHNode *nodes, const __global uint *order,                          \
        const __global float4 *texels, const __global TextureInfo *texinfo
#define TRACE_PASS P, objects, materials, lights, nodes, order, texels, texinfo

#define STACK_SIZE (TESSERA_MAX_DEPTH + 2)

typedef struct {
    real3 o, d;
    real3 w;   /* absolute weight: product of the weights from the primary ray down */
    real3 rel; /* weight into the parent ray (O_r or O_t of the surface that spawned it) */
    int depth;
    int parent; /* clamped mode: index of the parent node */
} RayItem;

/* Shade the nearest hit of ray (o, d): local term, and the secondary rays it spawns. */
inline real3 shade_hit(TRACE_ARGS, real3 o, real3 d, const Hit* hit, int depth, real3 w,
                       RayItem* kids, int* n_kids, uint* rays) {
    const __global Object* ob = &objects[hit->object];
    const __global Material* m = &materials[ob->material];
    real3 p = o + hit->t * d;
    real3 Ng = hit_normal(ob, hit);
    bool front = dot(Ng, d) < R(0.0); /* entering a closed object */
    real3 N = front ? Ng : -Ng;
    real3 V = -d;
    real3 diffuse = V3(m->diffuse);
#if TESSERA_TEXTURES
    if (m->texture >= 0) {
        real3 T = texture_lookup(m, texels, texinfo, texture_uv(ob, hit));
        real b = (real)m->tex.z;
        diffuse = (R(1.0) - b) * diffuse + b * (real)m->tex.w * T;
    }
#endif
    real3 direct = shade_local(P, objects, nodes, order, lights, m, diffuse, p, N, V, rays);
    *n_kids = 0;
#if TESSERA_REFLECTION || TESSERA_REFRACTION
    if (depth < TESSERA_MAX_DEPTH) {
        real3 refl = d - R(2.0) * dot(d, N) * N;
#if TESSERA_REFLECTION
        real3 wr = w * V3(m->reflective);
        if (max3(wr) > (real)P->weight_cutoff) {
            kids[*n_kids] = (RayItem){offset_ray(p, N), refl, wr, V3(m->reflective), depth + 1, 0};
            *n_kids += 1;
        }
#endif
#if TESSERA_REFRACTION
        real3 wt = w * V3(m->transparent);
        if (max3(wt) > (real)P->weight_cutoff) {
            bool closed = ob->type == SHAPE_SPHERE || ob->type == SHAPE_BOX ||
                          ((ob->type == SHAPE_CYLINDER || ob->type == SHAPE_CONE) &&
                           (ob->flags & OBJ_CAPPED));
            real3 dir = d, org;
            if (closed) {
                /* Snell: eta = 1/ior entering, ior leaving; TIR takes the reflected ray. */
                real ior = (real)m->specular.w;
                real eta = front ? R(1.0) / ior : ior;
                real cosi = -dot(d, N);
                real k = R(1.0) - eta * eta * (R(1.0) - cosi * cosi);
                if (k < R(0.0)) {
                    dir = refl;
                    org = offset_ray(p, N);
                } else {
                    dir = normalize(eta * d + (eta * cosi - sqrt(k)) * N);
                    org = offset_ray(p, -N);
                }
            } else {
                org = offset_ray(p, -N); /* thin sheet: the ray goes on unbent */
            }
            kids[*n_kids] = (RayItem){org, dir, wt, V3(m->transparent), depth + 1, 0};
            *n_kids += 1;
        }
#endif
    }
#endif
    return direct;
}

#if !TESSERA_CLAMP_BOUNCES
/* Radiance of a primary ray: the ray tree in depth-first order, each ray carrying the
 * product of the weights above it; a ray whose weight is below the cutoff is not traced. */
inline real3 trace(TRACE_ARGS, real3 o, real3 d, uint* rays) {
    RayItem stack[STACK_SIZE];
    int sp = 0;
    stack[sp++] = (RayItem){o, d, (real3)(R(1.0)), (real3)(R(1.0)), 0, -1};
    real3 color = (real3)(R(0.0));
    while (sp > 0) {
        RayItem r = stack[--sp];
        *rays += 1u;
        Hit hit;
        hit.t = REAL_MAX;
        if (!scene_intersect(P, objects, nodes, order, r.o, r.d, &hit)) {
            color += r.w * V3(P->background);
            continue;
        }
        RayItem kids[2];
        int n_kids;
        real3 direct = shade_hit(TRACE_PASS, r.o, r.d, &hit, r.depth, r.w, kids, &n_kids, rays);
        color += r.w * direct;
        for (int k = 0; k < n_kids; ++k) stack[sp++] = kids[k];
    }
    return color;
}
#else
/* Clamped bounces: a ray returns clamp(local + O_r trace(refl) + O_t trace(refr), 0, 1), so
 * children must finish before their parent: post-order on a node stack. Node weights are
 * relative to the parent; the cutoff uses the absolute weight. */
inline real3 trace(TRACE_ARGS, real3 o, real3 d, uint* rays) {
    RayItem stack[STACK_SIZE];
    real3 acc[STACK_SIZE + 1];
    real3 wrel[STACK_SIZE + 1];
    int parent[STACK_SIZE + 1];
    int pending[STACK_SIZE + 1];
    int sp = 0, np = 0;
    real3 result = (real3)(R(0.0));
    stack[sp++] = (RayItem){o, d, (real3)(R(1.0)), (real3)(R(1.0)), 0, -1};
    while (sp > 0) {
        RayItem r = stack[--sp];
        *rays += 1u;
        int n = np++;
        parent[n] = r.parent;
        wrel[n] = r.rel;
        pending[n] = 0;
        Hit hit;
        hit.t = REAL_MAX;
        if (!scene_intersect(P, objects, nodes, order, r.o, r.d, &hit)) {
            acc[n] = V3(P->background);
        } else {
            RayItem kids[2];
            int n_kids;
            acc[n] = shade_hit(TRACE_PASS, r.o, r.d, &hit, r.depth, r.w, kids, &n_kids, rays);
            for (int k = 0; k < n_kids; ++k) {
                kids[k].parent = n;
                stack[sp++] = kids[k];
            }
            pending[n] = n_kids;
        }
        /* Finish every node whose children are all done, bottom-up; a finished node is on
         * top of the node stack (depth-first order), so popping it frees its slot. */
        while (n >= 0 && pending[n] == 0) {
            real3 v = clamp(acc[n], R(0.0), R(1.0));
            int p = parent[n];
            np = n;
            if (p < 0) {
                result = v;
                break;
            }
            acc[p] += wrel[n] * v;
            pending[p] -= 1;
            n = p;
        }
    }
    return result;
}
#endif

inline float4 render_pixel(TRACE_ARGS, uint x, uint y, int n) {
    real3 sum = (real3)(R(0.0));
    uint rays = 0u;
    real inv_n = R(1.0) / (real)n;
    for (int j = 0; j < n; ++j) {
        for (int i = 0; i < n; ++i) {
#if TESSERA_SUPERSAMPLE
            real sx = ((real)i + R(0.5)) * inv_n, sy = ((real)j + R(0.5)) * inv_n;
#else
            real sx = R(0.5), sy = R(0.5);
#endif
            real3 d = primary_direction(P, x, y, sx, sy);
            sum += trace(TRACE_PASS, (real3)(R(0.0)), d, &rays);
        }
    }
    real3 c = sum / (real)(n * n);
    return (float4)((float)c.x, (float)c.y, (float)c.z, (float)rays);
}

/* One tile: work-item (gx, gy) renders pixel (x0 + gx, y0 + gy); the global size is padded
 * to a fixed multiple so every tile uses the same compiled work-group function. */
__kernel void render_tile(TRACE_ARGS, int x0, int y0, int tw, int th, int n,
                          __global float4* out) {
    int gx = get_global_id(0), gy = get_global_id(1);
    if (gx >= tw || gy >= th) return;
    out[gy * tw + gx] = render_pixel(TRACE_PASS, (uint)(x0 + gx), (uint)(y0 + gy), n);
}

/* A list of pixels (adaptive refinement): pixel ids are y * width + x. */
__kernel void render_pixels(TRACE_ARGS, __global const uint* ids, int count, int n,
                            __global float4* out) {
    int g = get_global_id(0);
    if (g >= count) return;
    uint id = ids[g];
    out[g] = render_pixel(TRACE_PASS, id % P->width, id / P->width, n);
}

#ifndef offsetof
#define offsetof(T, f) ((uint)((size_t)&(((__private T*)0)->f)))
#endif
/* sizeof and offsetof of the shared structs, for the host's layout check. */
__kernel void layout_probe(__global uint* out) {
    if (get_global_id(0) != 0) return;
    out[0] = sizeof(Object);
    out[1] = offsetof(Object, p0);
    out[2] = offsetof(Object, type);
    out[3] = sizeof(Material);
    out[4] = offsetof(Material, tex);
    out[5] = offsetof(Material, texture);
    out[6] = sizeof(Light);
    out[7] = offsetof(Light, type);
    out[8] = sizeof(BVHNode);
    out[9] = sizeof(TextureInfo);
    out[10] = sizeof(Params);
    out[11] = offsetof(Params, h);
    out[12] = offsetof(Params, width);
    out[13] = offsetof(Params, n_nodes);
}
