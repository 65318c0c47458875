/* mesh.cl: triangle meshes. One instance is an Object of type SHAPE_MESH whose matrix maps
 * the camera-relative world into the mesh's (re-centred) object space; p0 holds, as uint
 * bits, (root node of the mesh's own BVH in the node buffer, first triangle, first
 * attribute float4 or 0xffffffff, -). Triangles are three float4 (v0, v1, v2) each in the
 * geometry buffer, in leaf order; attributes (normals, u v) four float4 per triangle:
 * (n0, u0) (n1, v0) (n2, u1) (v1, u2, v2, -).
 *
 * The ray-triangle test is the watertight test of Woop, Benthin and Wald (JCGT 2013) per
 * lane: the ray's dominant axis becomes z, the vertices are sheared into ray space and
 * the 2D edge functions decide. An edge shared by two triangles gives exactly opposite edge
 * function values in both (FP_CONTRACT is off), so a ray cannot slip between them. */

#if TESSERA_HAS_MESH

/* The packet's triangle-test constants, made once at the walk's first leaf. */
#define TRI_READY                   \
    do {                            \
        if (!tr_ready) {            \
            tr = tri_ray(o, d, active); \
            tr_ready = true;        \
        }                           \
    } while (0)

typedef struct {
    v3 o;
    vmask kx, ky, kz; /* per-lane axis permutation: kz is the dominant axis of d */
    vreal sx, sy, sz; /* shear constants */
    /* Packet-uniform shortcuts (same arithmetic, fewer vector operations): uk >= 0 when
     * every active lane has the permutation (uk, ukx, uky) (coherent rays), then ok3 holds
     * the origin permuted (x, y, z) = (o[ukx], o[uky], o[uk]); uo when every active lane
     * also has the same origin os (a pinhole camera's primary rays, shadow rays from one
     * point are not: their origins differ). */
    int uk, ukx, uky;
    v3 ok3;
    bool uo;
    real os[3];
} TriRay;

inline vreal pick_axis(v3 a, vmask k) { return select(select(a.x, a.y, k == VM(1)), a.z, k == VM(2)); }
inline vreal v3_comp(v3 a, int k) { return k == 0 ? a.x : (k == 1 ? a.y : a.z); }
inline real comp4(float4 a, int k) { return k == 0 ? (real)a.x : (k == 1 ? (real)a.y : (real)a.z); }

inline TriRay tri_ray(v3 o, v3 d, vmask active) {
    TriRay r;
    vreal ax = fabs(d.x), ay = fabs(d.y), az = fabs(d.z);
    r.kz = select(select(VM(2), VM(1), ay >= az), VM(0), (ax >= ay) & (ax >= az));
    r.kx = select(r.kz + VM(1), VM(0), r.kz == VM(2));
    r.ky = select(r.kx + VM(1), VM(0), r.kx == VM(2));
    vreal dz = pick_axis(d, r.kz);
    r.sx = pick_axis(d, r.kx) / dz;
    r.sy = pick_axis(d, r.ky) / dz;
    r.sz = VR(1.0) / dz;
    r.o = o;
    mask_t act[TESSERA_PACKET], kz[TESSERA_PACKET];
    real ox[TESSERA_PACKET], oy[TESSERA_PACKET], oz[TESSERA_PACKET];
    VSTORE(active, 0, act);
    VSTORE(r.kz, 0, kz);
    VSTORE(o.x, 0, ox);
    VSTORE(o.y, 0, oy);
    VSTORE(o.z, 0, oz);
    int k0 = -1;
    bool same_k = true, same_o = true;
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        if (!act[l]) continue;
        if (k0 < 0) {
            k0 = (int)kz[l];
            r.os[0] = ox[l];
            r.os[1] = oy[l];
            r.os[2] = oz[l];
        }
        same_k &= (int)kz[l] == k0;
        same_o &= ox[l] == r.os[0] && oy[l] == r.os[1] && oz[l] == r.os[2];
    }
    r.uk = same_k ? k0 : -1;
    r.ukx = k0 == 2 ? 0 : k0 + 1;
    r.uky = r.ukx == 2 ? 0 : r.ukx + 1;
    r.uo = same_k && same_o && k0 >= 0;
    if (r.uk >= 0) r.ok3 = v3_make(v3_comp(o, r.ukx), v3_comp(o, r.uky), v3_comp(o, r.uk));
    return r;
}

/* Lanes hitting triangle (a, b, c) in (0, tmax): t and the barycentric weights of a, b, c. */
/* Only the lanes in `active` are tested; t and the weights are set when some lane hits.
 * The packet-uniform paths compute the same values as the per-lane one (the vertex
 * differences in scalar, or permuted without selects). */
inline vmask tri_intersect(const TriRay* r, float4 a, float4 b, float4 c, vreal tmax, vmask active,
                           vreal* t_out, vreal* wa, vreal* wb, vreal* wc) {
    vreal Az, Bz, Cz, Ax, Ay, Bx, By, Cx, Cy;
    if (r->uo) {
        int kx = r->ukx, ky = r->uky, kz = r->uk;
        real ox = r->os[kx], oy = r->os[ky], oz = r->os[kz];
        real az = comp4(a, kz) - oz, bz = comp4(b, kz) - oz, cz = comp4(c, kz) - oz;
        Az = VR(az);
        Bz = VR(bz);
        Cz = VR(cz);
        Ax = VR(comp4(a, kx) - ox) - r->sx * Az, Ay = VR(comp4(a, ky) - oy) - r->sy * Az;
        Bx = VR(comp4(b, kx) - ox) - r->sx * Bz, By = VR(comp4(b, ky) - oy) - r->sy * Bz;
        Cx = VR(comp4(c, kx) - ox) - r->sx * Cz, Cy = VR(comp4(c, ky) - oy) - r->sy * Cz;
    } else if (r->uk >= 0) {
        int kx = r->ukx, ky = r->uky, kz = r->uk;
        Az = VR(comp4(a, kz)) - r->ok3.z, Bz = VR(comp4(b, kz)) - r->ok3.z, Cz = VR(comp4(c, kz)) - r->ok3.z;
        Ax = (VR(comp4(a, kx)) - r->ok3.x) - r->sx * Az, Ay = (VR(comp4(a, ky)) - r->ok3.y) - r->sy * Az;
        Bx = (VR(comp4(b, kx)) - r->ok3.x) - r->sx * Bz, By = (VR(comp4(b, ky)) - r->ok3.y) - r->sy * Bz;
        Cx = (VR(comp4(c, kx)) - r->ok3.x) - r->sx * Cz, Cy = (VR(comp4(c, ky)) - r->ok3.y) - r->sy * Cz;
    } else {
        v3 A = v3_sub(v3_splat(a), r->o), B = v3_sub(v3_splat(b), r->o), C = v3_sub(v3_splat(c), r->o);
        Az = pick_axis(A, r->kz), Bz = pick_axis(B, r->kz), Cz = pick_axis(C, r->kz);
        Ax = pick_axis(A, r->kx) - r->sx * Az, Ay = pick_axis(A, r->ky) - r->sy * Az;
        Bx = pick_axis(B, r->kx) - r->sx * Bz, By = pick_axis(B, r->ky) - r->sy * Bz;
        Cx = pick_axis(C, r->kx) - r->sx * Cz, Cy = pick_axis(C, r->ky) - r->sy * Cz;
    }
    vreal U = Cx * By - Cy * Bx;
    vreal V = Ax * Cy - Ay * Cx;
    vreal W = Bx * Ay - By * Ax;
    vmask miss = ((U < VR(0.0)) | (V < VR(0.0)) | (W < VR(0.0))) &
                 ((U > VR(0.0)) | (V > VR(0.0)) | (W > VR(0.0)));
    if (!any(active & ~miss)) return VM(0);
    vreal det = U + V + W;
    miss |= det == VR(0.0);
    vreal T = U * (r->sz * Az) + V * (r->sz * Bz) + W * (r->sz * Cz);
    vreal inv = VR(1.0) / select(det, VR(1.0), miss);
    vreal t = T * inv;
    *t_out = t;
    *wa = U * inv;
    *wb = V * inv;
    *wc = W * inv;
    return active & ~miss & (t > VR(0.0)) & (t < tmax);
}

#if TESSERA_BVH_WIDTH > 2
/* Per-ray mode (TESSERA_RAY_LANES): the watertight test for one ray, the same arithmetic
 * as tri_intersect lane by lane (so both modes give the same bits). */
typedef struct {
    real o[3];
    int kx, ky, kz;
    real sx, sy, sz;
} TriRay1;

inline TriRay1 tri_ray1(real ox, real oy, real oz, real dx, real dy, real dz) {
    TriRay1 r;
    real ax = fabs(dx), ay = fabs(dy), az = fabs(dz);
    r.kz = (ax >= ay && ax >= az) ? 0 : (ay >= az ? 1 : 2);
    r.kx = r.kz == 2 ? 0 : r.kz + 1;
    r.ky = r.kx == 2 ? 0 : r.kx + 1;
    real d[3] = {dx, dy, dz};
    real dzk = d[r.kz];
    r.sx = d[r.kx] / dzk;
    r.sy = d[r.ky] / dzk;
    r.sz = R(1.0) / dzk;
    r.o[0] = ox;
    r.o[1] = oy;
    r.o[2] = oz;
    return r;
}

/* Whether the ray hits triangle (a, b, c) in (0, tmax): t and the weights of a, b, c. */
inline bool tri_intersect1(const TriRay1* r, float4 a, float4 b, float4 c, real tmax, real* t_out,
                           real* wa, real* wb, real* wc) {
    real Az = comp4(a, r->kz) - r->o[r->kz], Bz = comp4(b, r->kz) - r->o[r->kz];
    real Cz = comp4(c, r->kz) - r->o[r->kz];
    real Ax = (comp4(a, r->kx) - r->o[r->kx]) - r->sx * Az, Ay = (comp4(a, r->ky) - r->o[r->ky]) - r->sy * Az;
    real Bx = (comp4(b, r->kx) - r->o[r->kx]) - r->sx * Bz, By = (comp4(b, r->ky) - r->o[r->ky]) - r->sy * Bz;
    real Cx = (comp4(c, r->kx) - r->o[r->kx]) - r->sx * Cz, Cy = (comp4(c, r->ky) - r->o[r->ky]) - r->sy * Cz;
    real U = Cx * By - Cy * Bx;
    real V = Ax * Cy - Ay * Cx;
    real W = Bx * Ay - By * Ax;
    if ((U < R(0.0) || V < R(0.0) || W < R(0.0)) && (U > R(0.0) || V > R(0.0) || W > R(0.0)))
        return false;
    real det = U + V + W;
    if (det == R(0.0)) return false;
    real T = U * (r->sz * Az) + V * (r->sz * Bz) + W * (r->sz * Cz);
    real inv = R(1.0) / det;
    real t = T * inv;
    if (!(t > R(0.0) && t < tmax)) return false;
    *t_out = t;
    *wa = U * inv;
    *wb = V * inv;
    *wc = W * inv;
    return true;
}

/* Nearest triangle of the mesh whose wide BVH starts at `root` for one ray, nearer than
 * *best: the triangle index (0xffffffff: none) and its weights. */
inline uint mesh_ray_walk(const __global BVHNode* nodes, const __global float4* geom, uint root,
                          const WideRay* wr, const TriRay1* tr, real* best, real* wa, real* wb,
                          real* wc) {
    RayStack st;
    st.node[0] = root;
    st.count[0] = 0u;
    st.entry[0] = R(0.0);
    st.sp = 1;
    uint found = 0xffffffffu;
    uint node, count;
    while (ray_pop(&st, *best, &node, &count)) {
        if (count == 0u) {
            ray_push(&st, nodes, node, wr, *best);
            continue;
        }
        for (uint k = node; k < node + count; ++k) {
            const __global float4* tri = &geom[3u * k];
            real t, a, b, c;
            if (tri_intersect1(tr, tri[0], tri[1], tri[2], *best, &t, &a, &b, &c)) {
                *best = t;
                *wa = a;
                *wb = b;
                *wc = c;
                found = k;
            }
        }
    }
    return found;
}

/* Whether some triangle of the mesh lies on the ray within (0, tmax). */
inline bool mesh_ray_any(const __global BVHNode* nodes, const __global float4* geom, uint root,
                         const WideRay* wr, const TriRay1* tr, real tmax) {
    RayStack st;
    st.node[0] = root;
    st.count[0] = 0u;
    st.entry[0] = R(0.0);
    st.sp = 1;
    uint node, count;
    while (ray_pop(&st, tmax, &node, &count)) {
        if (count == 0u) {
            ray_push(&st, nodes, node, wr, tmax);
            continue;
        }
        for (uint k = node; k < node + count; ++k) {
            const __global float4* tri = &geom[3u * k];
            real t, a, b, c;
            if (tri_intersect1(tr, tri[0], tri[1], tri[2], tmax, &t, &a, &b, &c)) return true;
        }
    }
    return false;
}

/* Lane l's ray as the per-ray walks take it. */
inline void lane_rays(v3 o, v3 d, v3 inv, int l, WideRay* wr, TriRay1* tr) {
    real ox[TESSERA_PACKET], oy[TESSERA_PACKET], oz[TESSERA_PACKET];
    real dx[TESSERA_PACKET], dy[TESSERA_PACKET], dz[TESSERA_PACKET];
    real ix[TESSERA_PACKET], iy[TESSERA_PACKET], iz[TESSERA_PACKET];
    VSTORE(o.x, 0, ox); VSTORE(o.y, 0, oy); VSTORE(o.z, 0, oz);
    VSTORE(d.x, 0, dx); VSTORE(d.y, 0, dy); VSTORE(d.z, 0, dz);
    VSTORE(inv.x, 0, ix); VSTORE(inv.y, 0, iy); VSTORE(inv.z, 0, iz);
    wr->o[0] = ox[l]; wr->o[1] = oy[l]; wr->o[2] = oz[l];
    wr->inv[0] = ix[l]; wr->inv[1] = iy[l]; wr->inv[2] = iz[l];
    *tr = tri_ray1(ox[l], oy[l], oz[l], dx[l], dy[l], dz[l]);
}

/* How many lanes of a mask are set. */
inline int lanes_set(vmask m) {
    mask_t b[TESSERA_PACKET];
    VSTORE(m, 0, b);
    int n = 0;
    for (int l = 0; l < TESSERA_PACKET; ++l) n += b[l] != 0;
    return n;
}
#endif

/* The triangles [first, first + count) of one leaf against the active lanes: where one is
 * nearer than *best, record it (t, normal, (u, v)). */
inline void mesh_leaf(const __global Object* ob, const __global float4* geom, const TriRay* tr,
                      uint attr, uint first, uint count, vmask active, vreal* best,
                      vmask* found, v3* n, vreal* u, vreal* v) {
    for (uint k = first; k < first + count; ++k) {
        const __global float4* tri = &geom[3u * k];
        vreal t, wa, wb, wc;
        vmask ok = tri_intersect(tr, tri[0], tri[1], tri[2], *best, active, &t, &wa, &wb, &wc);
        if (!any(ok)) continue;
        *best = select(*best, t, ok);
        *found |= ok;
        v3 nk;
        if ((ob->flags & OBJ_SMOOTH) != 0u) {
            const __global float4* at = &geom[attr + 4u * (k - as_uint(ob->p0.y))];
            nk = v3_add(v3_add(v3_scale(v3_splat(at[0]), wa), v3_scale(v3_splat(at[1]), wb)),
                        v3_scale(v3_splat(at[2]), wc));
        } else {
            float4 e1 = tri[1] - tri[0], e2 = tri[2] - tri[0];
            nk = v3_make(VR(e1.y * e2.z - e1.z * e2.y), VR(e1.z * e2.x - e1.x * e2.z),
                         VR(e1.x * e2.y - e1.y * e2.x));
        }
        *n = v3_select(*n, nk, ok);
#if TESSERA_TEXTURES
        if ((ob->flags & OBJ_UV) != 0u) {
            const __global float4* at = &geom[attr + 4u * (k - as_uint(ob->p0.y))];
            vreal uk = wa * VR(at[0].w) + wb * VR(at[2].w) + wc * VR(at[3].y);
            vreal vk = wa * VR(at[1].w) + wb * VR(at[3].x) + wc * VR(at[3].z);
            *u = select(*u, uk, ok);
            *v = select(*v, vk, ok);
        }
#endif
    }
}

#if TESSERA_BVH_WIDTH > 2
/* mesh_intersect one active lane at a time (the per-ray mode): the same hits, normals and
 * (u, v) as the packet walk gives each lane. */
inline void mesh_per_ray(const __global Object* ob, const __global BVHNode* nodes,
                         const __global float4* geom, v3 o, v3 d, v3 inv, vmask active,
                         vreal* best, vmask* found, v3* n, vreal* u, vreal* v) {
    uint root = as_uint(ob->p0.x);
    uint attr = as_uint(ob->p0.z);
    mask_t act[TESSERA_PACKET], got[TESSERA_PACKET];
    real bt[TESSERA_PACKET], nx[TESSERA_PACKET], ny[TESSERA_PACKET], nz[TESSERA_PACKET];
    real uu[TESSERA_PACKET], vv[TESSERA_PACKET];
    VSTORE(active, 0, act);
    VSTORE(*best, 0, bt);
    VSTORE(n->x, 0, nx); VSTORE(n->y, 0, ny); VSTORE(n->z, 0, nz);
    VSTORE(*u, 0, uu); VSTORE(*v, 0, vv);
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        got[l] = 0;
        if (!act[l]) continue;
        WideRay wr;
        TriRay1 tr;
        lane_rays(o, d, inv, l, &wr, &tr);
        real wa, wb, wc;
        uint k = mesh_ray_walk(nodes, geom, root, &wr, &tr, &bt[l], &wa, &wb, &wc);
        if (k == 0xffffffffu) continue;
        got[l] = -1;
        const __global float4* tri = &geom[3u * k];
        if ((ob->flags & OBJ_SMOOTH) != 0u) {
            const __global float4* at = &geom[attr + 4u * (k - as_uint(ob->p0.y))];
            nx[l] = (R(at[0].x) * wa + R(at[1].x) * wb) + R(at[2].x) * wc;
            ny[l] = (R(at[0].y) * wa + R(at[1].y) * wb) + R(at[2].y) * wc;
            nz[l] = (R(at[0].z) * wa + R(at[1].z) * wb) + R(at[2].z) * wc;
        } else {
            float4 e1 = tri[1] - tri[0], e2 = tri[2] - tri[0];
            nx[l] = R(e1.y * e2.z - e1.z * e2.y);
            ny[l] = R(e1.z * e2.x - e1.x * e2.z);
            nz[l] = R(e1.x * e2.y - e1.y * e2.x);
        }
#if TESSERA_TEXTURES
        if ((ob->flags & OBJ_UV) != 0u) {
            const __global float4* at = &geom[attr + 4u * (k - as_uint(ob->p0.y))];
            uu[l] = (wa * R(at[0].w) + wb * R(at[2].w)) + wc * R(at[3].y);
            vv[l] = (wa * R(at[1].w) + wb * R(at[3].x)) + wc * R(at[3].z);
        }
#endif
    }
    *best = VLOAD(0, bt);
    *found = VLOAD(0, got);
    *n = v3_make(VLOAD(0, nx), VLOAD(0, ny), VLOAD(0, nz));
    *u = VLOAD(0, uu);
    *v = VLOAD(0, vv);
}
#endif

/* Nearest triangle of one instance, for the active lanes, nearer than tmax: t, the
 * object-space normal (geometric, or interpolated with OBJ_SMOOTH) and (u, v). */
inline vmask mesh_intersect(const __global Object* ob, const __global BVHNode* nodes,
                            const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax,
                            vreal* t_out, v3* n_out, vreal* u_out, vreal* v_out) {
    uint root = as_uint(ob->p0.x);
    uint attr = as_uint(ob->p0.z);
    TriRay tr; /* set at the first leaf: a packet that misses the mesh skips it */
    bool tr_ready = false;
    v3 inv = safe_inverse(d);
    vreal best = tmax;
    vmask found = VM(0);
    v3 n = v3_make(VR(0.0), VR(0.0), VR(1.0));
    vreal u = VR(0.0), v = VR(0.0);
#if TESSERA_BVH_WIDTH > 2
    if (lanes_set(active) <= TESSERA_RAY_LANES) {
        mesh_per_ray(ob, nodes, geom, o, d, inv, active, &best, &found, &n, &u, &v);
    } else {
        WideStack st;
        wide_start(&st, root, o, inv, active);
        uint node, count;
        while (wide_pop(&st, best, active, &node, &count)) {
            if (count == 0u) {
                wide_push(&st, nodes, node, o, inv, best, active);
            } else {
                TRI_READY;
                mesh_leaf(ob, geom, &tr, attr, node, count, active, &best, &found, &n, &u, &v);
            }
        }
    }
#else
    uint signs = packet_dir_signs(d, active);
    real os[3];
    bool uo = uniform_origin(o, active, os);
    uint stack[BVH_STACK];
    int sp = 0;
    uint node = root;
    while (true) {
        const __global BVHNode* nd = &nodes[node];
        if (any(node_hit_from(nd, uo, os, o, inv, best, active))) {
            uint count = NODE_COUNT(nd);
            uint first = NODE_FIRST(nd);
            if (count > 0u) {
                TRI_READY;
                mesh_leaf(ob, geom, &tr, attr, first, count, active, &best, &found, &n, &u, &v);
            } else {
                uint near_first = (signs >> NODE_AXIS(nd)) & 1u;
                stack[sp++] = first + 1u - near_first;
                node = first + near_first;
                continue;
            }
        }
        if (sp == 0) break;
        node = stack[--sp];
    }
#endif
    *t_out = best;
    *n_out = n;
    *u_out = u;
    *v_out = v;
    return found;
}

/* Lanes for which some triangle of the instance lies in (0, tmax); stops when all do. */
inline vmask mesh_any_hit(const __global Object* ob, const __global BVHNode* nodes,
                          const __global float4* geom, v3 o, v3 d, vreal tmax, vmask active) {
    TriRay tr; /* set at the first leaf: a packet that misses the mesh skips it */
    bool tr_ready = false;
    v3 inv = safe_inverse(d);
    vmask occ = VM(0);
#if TESSERA_BVH_WIDTH > 2
    if (lanes_set(active) <= TESSERA_RAY_LANES) {
        mask_t act[TESSERA_PACKET], hit[TESSERA_PACKET];
        VSTORE(active, 0, act);
        real tm[TESSERA_PACKET];
        VSTORE(tmax, 0, tm);
        for (int l = 0; l < TESSERA_PACKET; ++l) {
            hit[l] = 0;
            if (!act[l]) continue;
            WideRay wr;
            TriRay1 tr1;
            lane_rays(o, d, inv, l, &wr, &tr1);
            hit[l] = mesh_ray_any(nodes, geom, as_uint(ob->p0.x), &wr, &tr1, tm[l]) ? -1 : 0;
        }
        return VLOAD(0, hit);
    }
    WideStack st;
    wide_start(&st, as_uint(ob->p0.x), o, inv, active);
    uint node, count;
    while (wide_pop(&st, tmax, active & ~occ, &node, &count)) {
        if (count == 0u) {
            wide_push(&st, nodes, node, o, inv, tmax, active & ~occ);
            continue;
        }
        TRI_READY;
        for (uint k = node; k < node + count; ++k) {
            const __global float4* tri = &geom[3u * k];
            vreal t, wa, wb, wc;
            occ |= tri_intersect(&tr, tri[0], tri[1], tri[2], tmax, active & ~occ, &t, &wa, &wb, &wc);
            if (!any(active & ~occ)) return occ;
        }
    }
#else
    uint signs = packet_dir_signs(d, active);
    real os[3];
    bool uo = uniform_origin(o, active, os);
    uint stack[BVH_STACK];
    int sp = 0;
    uint node = as_uint(ob->p0.x);
    while (true) {
        const __global BVHNode* nd = &nodes[node];
        if (any(node_hit_from(nd, uo, os, o, inv, tmax, active & ~occ))) {
            uint count = NODE_COUNT(nd);
            uint first = NODE_FIRST(nd);
            if (count > 0u) {
                TRI_READY;
                for (uint k = first; k < first + count; ++k) {
                    const __global float4* tri = &geom[3u * k];
                    vreal t, wa, wb, wc;
                    occ |= tri_intersect(&tr, tri[0], tri[1], tri[2], tmax, active & ~occ, &t, &wa, &wb, &wc);
                    if (!any(active & ~occ)) return occ;
                }
            } else {
                /* near child first: occluders next to the surface are met soonest */
                uint near_first = (signs >> NODE_AXIS(nd)) & 1u;
                stack[sp++] = first + 1u - near_first;
                node = first + near_first;
                continue;
            }
        }
        if (sp == 0) break;
        node = stack[--sp];
    }
#endif
    return occ;
}

/* The entry points dispatch.cl calls for this shape (kernels/shapes/dispatch.cl: every
 * shape has shape_<name>_hit and shape_<name>_occluded with these parameters): */
inline vmask shape_mesh_hit(const __global Object* ob, const __global BVHNode* nodes,
                     const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax,
                     vreal* t, v3* n, bool* closed, vreal* u, vreal* v) {
    *closed = (ob->flags & OBJ_CAPPED) != 0u;
    return mesh_intersect(ob, nodes, geom, o, d, active, tmax, t, n, u, v); /* (u, v) its own */
}

inline vmask shape_mesh_occluded(const __global Object* ob, const __global BVHNode* nodes,
                          const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax) {
    return mesh_any_hit(ob, nodes, geom, o, d, tmax, active);
}

#endif
