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

typedef struct {
    v3 o;
    vmask kx, ky, kz; /* per-lane axis permutation: kz is the dominant axis of d */
    vreal sx, sy, sz; /* shear constants */
} TriRay;

inline vreal pick_axis(v3 a, vmask k) { return select(select(a.x, a.y, k == VM(1)), a.z, k == VM(2)); }

inline TriRay tri_ray(v3 o, v3 d) {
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
    return r;
}

/* Lanes hitting triangle (a, b, c) in (0, tmax): t and the barycentric weights of a, b, c. */
inline vmask tri_intersect(const TriRay* r, float4 a, float4 b, float4 c, vreal tmax, vreal* t_out,
                           vreal* wa, vreal* wb, vreal* wc) {
    v3 A = v3_sub(v3_splat(a), r->o), B = v3_sub(v3_splat(b), r->o), C = v3_sub(v3_splat(c), r->o);
    vreal Az = pick_axis(A, r->kz), Bz = pick_axis(B, r->kz), Cz = pick_axis(C, r->kz);
    vreal Ax = pick_axis(A, r->kx) - r->sx * Az, Ay = pick_axis(A, r->ky) - r->sy * Az;
    vreal Bx = pick_axis(B, r->kx) - r->sx * Bz, By = pick_axis(B, r->ky) - r->sy * Bz;
    vreal Cx = pick_axis(C, r->kx) - r->sx * Cz, Cy = pick_axis(C, r->ky) - r->sy * Cz;
    vreal U = Cx * By - Cy * Bx;
    vreal V = Ax * Cy - Ay * Cx;
    vreal W = Bx * Ay - By * Ax;
    vmask miss = ((U < VR(0.0)) | (V < VR(0.0)) | (W < VR(0.0))) &
                 ((U > VR(0.0)) | (V > VR(0.0)) | (W > VR(0.0)));
    vreal det = U + V + W;
    miss |= det == VR(0.0);
    vreal T = U * (r->sz * Az) + V * (r->sz * Bz) + W * (r->sz * Cz);
    vreal inv = VR(1.0) / select(det, VR(1.0), miss);
    vreal t = T * inv;
    *t_out = t;
    *wa = U * inv;
    *wb = V * inv;
    *wc = W * inv;
    return ~miss & (t > VR(0.0)) & (t < tmax);
}

/* The triangles [first, first + count) of one leaf against the active lanes: where one is
 * nearer than *best, record it (t, normal, (u, v)). */
inline void mesh_leaf(const __global Object* ob, const __global float4* geom, const TriRay* tr,
                      uint attr, uint first, uint count, vmask active, vreal* best,
                      vmask* found, v3* n, vreal* u, vreal* v) {
    for (uint k = first; k < first + count; ++k) {
        const __global float4* tri = &geom[3u * k];
        vreal t, wa, wb, wc;
        vmask ok = tri_intersect(tr, tri[0], tri[1], tri[2], *best, &t, &wa, &wb, &wc) & active;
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

/* Nearest triangle of one instance, for the active lanes, nearer than tmax: t, the
 * object-space normal (geometric, or interpolated with OBJ_SMOOTH) and (u, v). */
inline vmask mesh_intersect(const __global Object* ob, const __global BVHNode* nodes,
                            const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax,
                            vreal* t_out, v3* n_out, vreal* u_out, vreal* v_out) {
    uint root = as_uint(ob->p0.x);
    uint attr = as_uint(ob->p0.z);
    TriRay tr = tri_ray(o, d);
    v3 inv = safe_inverse(d);
    vreal best = tmax;
    vmask found = VM(0);
    v3 n = v3_make(VR(0.0), VR(0.0), VR(1.0));
    vreal u = VR(0.0), v = VR(0.0);
#if TESSERA_BVH_WIDTH > 2
    WideStack st;
    wide_start(&st, root);
    uint node, count;
    while (wide_pop(&st, best, active, &node, &count)) {
        if (count == 0u)
            wide_push(&st, nodes, node, o, inv, best, active);
        else
            mesh_leaf(ob, geom, &tr, attr, node, count, active, &best, &found, &n, &u, &v);
    }
#else
    uint signs = packet_dir_signs(d, active);
    uint stack[BVH_STACK];
    int sp = 0;
    uint node = root;
    while (true) {
        const __global BVHNode* nd = &nodes[node];
        if (any(node_hit(nd, o, inv, best, active))) {
            uint count = NODE_COUNT(nd);
            uint first = NODE_FIRST(nd);
            if (count > 0u) {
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
    TriRay tr = tri_ray(o, d);
    v3 inv = safe_inverse(d);
    vmask occ = VM(0);
#if TESSERA_BVH_WIDTH > 2
    WideStack st;
    wide_start(&st, as_uint(ob->p0.x));
    uint node, count;
    while (wide_pop(&st, tmax, active & ~occ, &node, &count)) {
        if (count == 0u) {
            wide_push(&st, nodes, node, o, inv, tmax, active & ~occ);
            continue;
        }
        for (uint k = node; k < node + count; ++k) {
            const __global float4* tri = &geom[3u * k];
            vreal t, wa, wb, wc;
            occ |= tri_intersect(&tr, tri[0], tri[1], tri[2], tmax, &t, &wa, &wb, &wc) & active;
            if (!any(active & ~occ)) return occ;
        }
    }
#else
    uint stack[BVH_STACK];
    int sp = 0;
    uint node = as_uint(ob->p0.x);
    while (true) {
        const __global BVHNode* nd = &nodes[node];
        if (any(node_hit(nd, o, inv, tmax, active & ~occ))) {
            uint count = NODE_COUNT(nd);
            uint first = NODE_FIRST(nd);
            if (count > 0u) {
                for (uint k = first; k < first + count; ++k) {
                    const __global float4* tri = &geom[3u * k];
                    vreal t, wa, wb, wc;
                    occ |= tri_intersect(&tr, tri[0], tri[1], tri[2], tmax, &t, &wa, &wb, &wc) & active;
                    if (!any(active & ~occ)) return occ;
                }
            } else {
                stack[sp++] = first + 1u;
                node = first;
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
