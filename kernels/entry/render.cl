/* render.cl: the integrator (Whitted ray tree on an explicit stack of packets, no
 * recursion) and the __kernel entry points: a tile of pixels, a list of pixels (adaptive
 * refinement) and a layout probe for the host's struct mirror. */

#define TRACE_ARGS                                                                           \
    const __constant Params *P, const __global Object *objects,                             \
        const __global Material *materials, const __global Light *lights,                   \
        const __global BVHNode *nodes, const __global uint *order,                          \
        const __global float4 *texels, const __global TextureInfo *texinfo,                 \
        const __global float4 *geom
#define TRACE_PASS P, objects, materials, lights, nodes, order, texels, texinfo, geom

#define STACK_SIZE (TESSERA_MAX_DEPTH + 2)

/* A packet of rays of one depth. */
typedef struct {
    v3 o, d;
    v3 w;         /* absolute weight: product of the weights from the primary ray down */
    v3 rel;       /* weight into the parent ray (O_r or O_t of the surface that spawned it) */
    vmask active; /* lanes that carry a ray */
    int depth;
    int parent;   /* clamped mode: node index of the parent packet */
} RayPacket;

/* Shade the nearest hits of a packet: returns the local term per lane (background where
 * the ray missed) and the secondary packets it spawns. */
inline v3 shade_packet(TRACE_ARGS, const RayPacket* r, RayPacket* kids, int* n_kids,
                       vmask* rays PASS_HIT_PARAM) {
    Hit hit = no_hit();
    *rays -= r->active;
    *n_kids = 0;
    scene_intersect(P, objects, nodes, order, geom, r->o, r->d, r->active, &hit);
    vmask hitm = r->active & (hit.t < VR(REAL_MAX));
    v3 bg = v3_splat(P->background);
    if (!any(hitm)) return bg;

    MatLanes ml = material_lanes(hit.mat, hitm);
    SurfacePacket surf = gather_surface(materials, &ml);
    v3 p = v3_madd(r->o, r->d, hit.t);
    v3 Ng = v3_normalize(hit.n);
    vmask front = v3_dot(Ng, r->d) < VR(0.0); /* entering a closed object */
    v3 N = v3_select(v3_neg(Ng), Ng, front);
    v3 V = v3_neg(r->d);
#if TESSERA_PASSES
    if (r->depth == 0) passes_hit(materials, texels, texinfo, &hit, hitm, r->o, r->d, N, pk, pa);
#endif
    /* The local term: each material model's lanes take its material_<model>_shade
     * (kernels/shading/<model>.cl), the lanes that missed the background. */
    v3 direct = bg;
/* @material-cases */

#if TESSERA_REFLECTION || TESSERA_REFRACTION
    if (r->depth < TESSERA_MAX_DEPTH && r->depth < (int)P->max_depth) {
        vreal cut = VR(P->weight_cutoff);
        v3 refl = v3_madd(r->d, N, VR(-2.0) * v3_dot(r->d, N));
#if TESSERA_COURSE_TRANSMISSION
        /* The course's rule (image.transmission "course"): at the inside surface of a closed
         * object no reflected ray, and the ray leaving is weighted by 1 (O_t was applied
         * once, where it entered). */
        vmask inside = (P->transmission != 0u) ? (hit.closed & ~front) : VM(0);
#endif
#if TESSERA_REFLECTION
        v3 wr = v3_mul(r->w, surf.reflective);
        vmask rm = hitm & (v3_max(wr) > cut);
#if TESSERA_COURSE_TRANSMISSION
        rm &= ~inside;
#endif
        if (any(rm)) {
            RayPacket k = {offset_ray(p, N), refl, wr, surf.reflective, rm, r->depth + 1, 0};
            kids[(*n_kids)++] = k;
        }
#endif
#if TESSERA_REFRACTION
        v3 ot = surf.transparent;
#if TESSERA_COURSE_TRANSMISSION
        vmask pass = inside & (v3_max(ot) > VR(0.0));
        ot = v3_select(ot, v3_make(VR(1.0), VR(1.0), VR(1.0)), pass);
#endif
        v3 wt = v3_mul(r->w, ot);
        vmask tm = hitm & (v3_max(wt) > cut);
        if (any(tm)) {
            /* Snell: eta = 1/ior entering, ior leaving; TIR takes the reflected ray. Thin
             * sheets (planes, open cylinders and cones) let the ray go on unbent. */
            vreal eta = select(surf.ior, VR(1.0) / surf.ior, front);
            vreal cosi = -v3_dot(r->d, N);
            vreal k2 = VR(1.0) - eta * eta * (VR(1.0) - cosi * cosi);
            vmask tir = hit.closed & (k2 < VR(0.0));
            vmask bend = hit.closed & ~tir;
            v3 tdir = v3_normalize(v3_add(v3_scale(r->d, eta), v3_scale(N, eta * cosi - sqrt(fmax(k2, VR(0.0))))));
            v3 dir = v3_select(v3_select(r->d, tdir, bend), refl, tir);
            v3 org = offset_ray(p, v3_select(v3_neg(N), N, tir));
            RayPacket k = {org, dir, wt, ot, tm, r->depth + 1, 0};
            kids[(*n_kids)++] = k;
        }
#endif
    }
#endif
    return direct;
}

#if !TESSERA_CLAMP_BOUNCES
/* Radiance of a packet of primary rays: the ray tree depth first, each ray carrying the
 * product of the weights above it; a ray whose weight is below the cutoff is not traced. */
inline v3 trace(TRACE_ARGS, v3 o, v3 d, vmask active, vmask* rays PASS_HIT_PARAM) {
    RayPacket stack[STACK_SIZE];
    int sp = 0;
    v3 one = v3_make(VR(1.0), VR(1.0), VR(1.0));
    RayPacket primary = {o, d, one, one, active, 0, -1};
    stack[sp++] = primary;
    v3 color = v3_make(VR(0.0), VR(0.0), VR(0.0));
    while (sp > 0) {
        RayPacket r = stack[--sp];
        RayPacket kids[2];
        int n_kids;
        v3 direct = shade_packet(TRACE_PASS, &r, kids, &n_kids, rays PASS_HIT_ARG);
        v3 w = v3_make(select(VR(0.0), r.w.x, r.active), select(VR(0.0), r.w.y, r.active),
                       select(VR(0.0), r.w.z, r.active));
        color = v3_add(color, v3_mul(w, direct));
        for (int k = 0; k < n_kids; ++k) stack[sp++] = kids[k];
    }
    return color;
}
#else
/* Clamped bounces: a secondary ray returns clamp(local + O_r trace(refl) + O_t trace(refr),
 * 0, 1) into its parent (the primary ray is not clamped), so children finish before their
 * parent: post-order over a node stack of packets. A finished node is on top of the node
 * stack (depth-first order), so popping it frees its slot. */
inline v3 trace(TRACE_ARGS, v3 o, v3 d, vmask active, vmask* rays PASS_HIT_PARAM) {
    RayPacket stack[STACK_SIZE];
    v3 acc[STACK_SIZE + 1];
    v3 wrel[STACK_SIZE + 1];
    vmask act[STACK_SIZE + 1];
    int parent[STACK_SIZE + 1];
    int pending[STACK_SIZE + 1];
    int sp = 0, np = 0;
    v3 zero = v3_make(VR(0.0), VR(0.0), VR(0.0));
    v3 one = v3_make(VR(1.0), VR(1.0), VR(1.0));
    v3 result = zero;
    RayPacket primary = {o, d, one, one, active, 0, -1};
    stack[sp++] = primary;
    while (sp > 0) {
        RayPacket r = stack[--sp];
        int n = np++;
        parent[n] = r.parent;
        wrel[n] = r.rel;
        act[n] = r.active;
        RayPacket kids[2];
        int n_kids;
        acc[n] = shade_packet(TRACE_PASS, &r, kids, &n_kids, rays PASS_HIT_ARG);
        for (int k = 0; k < n_kids; ++k) {
            kids[k].parent = n;
            stack[sp++] = kids[k];
        }
        pending[n] = n_kids;
        while (n >= 0 && pending[n] == 0) {
            int pn = parent[n];
            np = n;
            if (pn < 0) {
                result = acc[n];
                break;
            }
            v3 v = v3_make(clamp(acc[n].x, VR(0.0), VR(1.0)), clamp(acc[n].y, VR(0.0), VR(1.0)),
                           clamp(acc[n].z, VR(0.0), VR(1.0)));
            v3 add = v3_mul(wrel[n], v);
            acc[pn] = v3_select(acc[pn], v3_add(acc[pn], add), act[n]);
            pending[pn] -= 1;
            n = pn;
        }
    }
    return result;
}
#endif

/* The pixels of lanes (x, y); lanes not in valid are skipped. Returns the average over the
 * pixel's samples and the number of rays traced per lane. The host passes n, the edge of
 * an n x n grid; the base pass of a scene with a non-square count (stratified sampling)
 * passes n = isqrt(samples) = P->grid_n and takes P->samples in the stratified pattern
 * (camera.cl: pattern_cell; n x n is the same grid, in the same order). */
inline v3 render_packet(TRACE_ARGS, vreal x, vreal y, vmask valid, int n, vmask* rays PASS_PARAM) {
    v3 sum = v3_make(VR(0.0), VR(0.0), VR(0.0));
    int count = (n == (int)P->grid_n) ? (int)P->samples : n * n;
    int rows = n, row_n = n, i = 0, j = 0;
    if (count != n * n) pattern_cell(0, count, &i, &j, &row_n, &rows);
    real inv_y = R(1.0) / (real)rows;
    int k = 0;
    for (j = 0; j < rows; ++j) {
        int nj = row_n;
        if (count != n * n) pattern_cell(k, count, &i, &j, &nj, &rows);
        real inv_x = R(1.0) / (real)nj;
        for (i = 0; i < nj; ++i, ++k) {
#if TESSERA_SUPERSAMPLE
            real sx = ((real)i + R(0.5)) * inv_x, sy = ((real)j + R(0.5)) * inv_y;
#else
            real sx = R(0.5), sy = R(0.5);
#endif
            v3 o, d;
            primary_ray(P, x, y, sx, sy, k, count, &o, &d);
#if TESSERA_PASSES
            v3 c = trace(TRACE_PASS, o, d, valid, rays, pa, k); /* passes_hit at the first hit */
#else
            v3 c = trace(TRACE_PASS, o, d, valid, rays);
#endif
            sum = v3_add(sum, c);
        }
    }
    return v3_scale(sum, VR(R(1.0) / (real)count));
}

/* Lane l's result goes to out[base + l] for l < count (a list of pixels), or with `block`
 * (a tile's block of pixels) to out[at[l]] for the lanes with at[l] >= 0. */
inline void store_packet(__global float4* out, int base, int count, bool block, vmask at, v3 c,
                         vmask rays) {
    real r[TESSERA_PACKET], g[TESSERA_PACKET], b[TESSERA_PACKET];
    mask_t k[TESSERA_PACKET], a[TESSERA_PACKET];
    VSTORE(c.x, 0, r);
    VSTORE(c.y, 0, g);
    VSTORE(c.z, 0, b);
    VSTORE(rays, 0, k);
    VSTORE(at, 0, a);
    for (int l = 0; l < count; ++l) {
        int o = block ? (int)a[l] : base + l;
        if (o >= 0) out[o] = (float4)((float)r[l], (float)g[l], (float)b[l], (float)k[l]);
    }
}

/* One launch renders either a tile or a list of pixels (one kernel, so the integrator is
 * compiled once). Tile mode (count == 0): each work-item renders one PACKET_BW x PACKET_BH
 * block of the tw x th tile at (x0, y0); the launch is padded to a fixed size so every
 * tile uses the same compiled work-group function (the host's gx x gy launch, gx *
 * TESSERA_PACKET >= tw, gy >= th and a multiple of PACKET_BH, holds every block). List
 * mode (count > 0, adaptive refinement): work-item g renders pixel ids
 * [g * TESSERA_PACKET, ...) of ids (y * width + x). */
__kernel void render(TRACE_ARGS, int x0, int y0, int tw, int th, int n,
                     __global const uint* ids, int count, __global float4* out PASS_OUT_PARAM) {
    vmask lanes = LANE_IDS;
    vreal x, y;
    vmask valid;
    int base, store;
    vmask at = VM(-1); /* tile mode: each lane's index in the tile's output */
    if (count == 0) {
        /* Work-item i (row-major over the launch) takes block i of the padded tile's
         * PACKET_BW x PACKET_BH blocks, row by row: a square-ish packet meets fewer BVH
         * nodes than a row of pixels (the launch shape is the host's, one row each). */
        int bpr = (int)get_global_size(0) * (TESSERA_PACKET / PACKET_BW); /* blocks per row */
        int i = get_global_id(1) * (int)get_global_size(0) + get_global_id(0);
        int bx = (i % bpr) * PACKET_BW, by = (i / bpr) * PACKET_BH;
        if (bx >= tw || by >= th) return;
        vmask px = VM(bx) + (lanes % VM(PACKET_BW)), py = VM(by) + lanes / VM(PACKET_BW);
        valid = (px < VM(tw)) & (py < VM(th));
        x = CONVERT_VREAL(VM(x0) + px);
        y = CONVERT_VREAL(VM(y0) + py);
        at = select(VM(-1), py * VM(tw) + px, valid);
        base = 0;
        store = TESSERA_PACKET;
    } else {
        base = (get_global_id(1) * get_global_size(0) + get_global_id(0)) * TESSERA_PACKET;
        if (base >= count) return;
        mask_t xs[TESSERA_PACKET], ys[TESSERA_PACKET];
        for (int l = 0; l < TESSERA_PACKET; ++l) {
            uint id = ids[min(base + l, count - 1)];
            xs[l] = (mask_t)(id % P->width);
            ys[l] = (mask_t)(id / P->width);
        }
        valid = (VM(base) + lanes) < VM(count);
        x = CONVERT_VREAL(VLOAD(0, xs));
        y = CONVERT_VREAL(VLOAD(0, ys));
        store = min(TESSERA_PACKET, count - base);
    }
    vmask rays = VM(0);
#if TESSERA_PASSES
    PassAcc pa;
    passes_init(&pa);
#endif
    v3 c = render_packet(TRACE_PASS, x, y, valid, n, &rays PASS_ARG);
    store_packet(out, base, store, count == 0, at, c, rays);
#if TESSERA_PASSES
    passes_store(pass_out, base, store, count == 0, at, &pa,
                 (n == (int)P->grid_n) ? (int)P->samples : n * n);
#endif
}

#ifndef offsetof
#define offsetof(T, f) ((uint)((size_t) & (((__private T*)0)->f)))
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
    out[14] = offsetof(Params, shadows);
    out[15] = offsetof(Params, lens_radius);
    out[16] = offsetof(Params, transmission);
}

/* Closest hit of arbitrary rays (tests and tools): out = (t, nx, ny, nz) with the unit
 * world normal facing the ray's origin side as stored (outward for closed shapes); t is
 * REAL_MAX where the ray misses. Directions need not be unit length. */
__kernel void probe_rays(TRACE_ARGS, __global const float4* origins, __global const float4* dirs,
                         int count, __global float4* out) {
    int base = get_global_id(0) * TESSERA_PACKET;
    if (base >= count) return;
    real ox[TESSERA_PACKET], oy[TESSERA_PACKET], oz[TESSERA_PACKET];
    real dx[TESSERA_PACKET], dy[TESSERA_PACKET], dz[TESSERA_PACKET];
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        int i = min(base + l, count - 1);
        ox[l] = origins[i].x; oy[l] = origins[i].y; oz[l] = origins[i].z;
        dx[l] = dirs[i].x; dy[l] = dirs[i].y; dz[l] = dirs[i].z;
    }
    Hit hit = no_hit();
    vmask valid = (VM(base) + LANE_IDS) < VM(count);
    scene_intersect(P, objects, nodes, order, geom, v3_make(VLOAD(0, ox), VLOAD(0, oy), VLOAD(0, oz)),
                    v3_make(VLOAD(0, dx), VLOAD(0, dy), VLOAD(0, dz)), valid, &hit);
    v3 n = v3_normalize(hit.n);
    real t[TESSERA_PACKET], nx[TESSERA_PACKET], ny[TESSERA_PACKET], nz[TESSERA_PACKET];
    VSTORE(hit.t, 0, t);
    VSTORE(n.x, 0, nx);
    VSTORE(n.y, 0, ny);
    VSTORE(n.z, 0, nz);
    for (int l = 0; l < min(TESSERA_PACKET, count - base); ++l)
        out[base + l] = (float4)((float)t[l], (float)nx[l], (float)ny[l], (float)nz[l]);
}

/* Any hit of arbitrary rays within (0, dirs.w) (tests and tools): out = 1 where blocked.
 * The same scene_occluded as shadow rays use. */
__kernel void probe_occluded(TRACE_ARGS, __global const float4* origins, __global const float4* dirs,
                             int count, __global int* out) {
    int base = get_global_id(0) * TESSERA_PACKET;
    if (base >= count) return;
    real ox[TESSERA_PACKET], oy[TESSERA_PACKET], oz[TESSERA_PACKET];
    real dx[TESSERA_PACKET], dy[TESSERA_PACKET], dz[TESSERA_PACKET], tm[TESSERA_PACKET];
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        int i = min(base + l, count - 1);
        ox[l] = origins[i].x; oy[l] = origins[i].y; oz[l] = origins[i].z;
        dx[l] = dirs[i].x; dy[l] = dirs[i].y; dz[l] = dirs[i].z; tm[l] = dirs[i].w;
    }
    vmask valid = (VM(base) + LANE_IDS) < VM(count);
    vmask occ = scene_occluded(P, objects, nodes, order, geom, v3_make(VLOAD(0, ox), VLOAD(0, oy), VLOAD(0, oz)),
                               v3_make(VLOAD(0, dx), VLOAD(0, dy), VLOAD(0, dz)), VLOAD(0, tm), valid);
    mask_t o[TESSERA_PACKET];
    VSTORE(occ, 0, o);
    for (int l = 0; l < min(TESSERA_PACKET, count - base); ++l) out[base + l] = o[l] ? 1 : 0;
}
