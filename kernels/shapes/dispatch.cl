/* dispatch.cl: the one switch over shape types, and the scene walk (BVH or brute force
 * over the bounded objects; planes apart) for closest hit and any hit. */

/* Intersect one bounded or plane object; on a nearer hit, fill the hit record. */
inline bool object_intersect(const __global Object* ob, uint index, real3 ro, real3 rd, real tmin,
                             Hit* hit) {
    real3 o = ro, d = rd;
#if TESSERA_TRANSFORMS
    if (!(ob->flags & OBJ_IDENTITY)) {
        o = xform_point(ob, ro);
        d = xform_vector(ob, rd);
    }
#endif
    real t;
    uint part = 0u;
    bool ok = false;
    switch (ob->type) {
#if TESSERA_HAS_SPHERE
        case SHAPE_SPHERE: ok = sphere_intersect(V3(ob->p0), (real)ob->p0.w, o, d, tmin, hit->t, &t); break;
#endif
#if TESSERA_HAS_BOX
        case SHAPE_BOX: ok = box_intersect(V3(ob->p0), V3(ob->p1), o, d, tmin, hit->t, &t, &part); break;
#endif
#if TESSERA_HAS_CYLINDER
        case SHAPE_CYLINDER:
            ok = cylinder_intersect((real)ob->p0.x, (real)ob->p0.y, (real)ob->p0.z,
                                    (ob->flags & OBJ_CAPPED) != 0u, o, d, tmin, hit->t, &t, &part);
            break;
#endif
#if TESSERA_HAS_CONE
        case SHAPE_CONE:
            ok = cone_intersect((real)ob->p0.x, (real)ob->p0.y, (real)ob->p0.z,
                                (ob->flags & OBJ_CAPPED) != 0u, o, d, tmin, hit->t, &t, &part);
            break;
#endif
#if TESSERA_HAS_PLANE
        case SHAPE_PLANE: ok = plane_intersect(V3(ob->p0), (real)ob->p0.w, o, d, tmin, hit->t, &t); break;
#endif
        default: break;
    }
    if (ok) {
        hit->t = t;
        hit->object = index;
        hit->part = part;
        hit->p_obj = o + t * d;
    }
    return ok;
}

/* Any hit in (tmin, tmax): shadow rays stop at the first blocker. */
inline bool object_occluded(const __global Object* ob, real3 ro, real3 rd, real tmin, real tmax) {
    Hit h;
    h.t = tmax;
    return object_intersect(ob, 0u, ro, rd, tmin, &h);
}

/* Slab test of a BVH node box against the ray, within (0, tmax). */
inline bool node_hit(const __global BVHNode* nd, real3 ro, real3 inv, real tmax) {
    real3 ta = (V3(nd->bmin) - ro) * inv;
    real3 tb = (V3(nd->bmax) - ro) * inv;
    real3 tn = fmin(ta, tb), tf = fmax(ta, tb);
    real t0 = fmax(fmax(tn.x, tn.y), fmax(tn.z, R(0.0)));
    real t1 = fmin(fmin(tf.x, tf.y), fmin(tf.z, tmax));
    return t0 <= t1;
}

#define BVH_STACK 64

/* Closest hit over the whole scene. Objects [0, n_objects) are bounded (BVH order when the
 * BVH is on), [n_objects, n_objects + n_planes) are planes. */
inline bool scene_intersect(const __constant Params* P, const __global Object* objects,
                            const __global BVHNode* nodes, const __global uint* order, real3 ro,
                            real3 rd, Hit* hit) {
    bool any = false;
#if TESSERA_HAS_PLANE
    for (uint i = P->n_objects; i < P->n_objects + P->n_planes; ++i)
        any |= object_intersect(&objects[i], i, ro, rd, R(0.0), hit);
#endif
#if TESSERA_USE_BVH
    real3 inv = R(1.0) / rd;
    uint stack[BVH_STACK];
    int sp = 0;
    uint node = 0u;
    if (P->n_nodes == 0u) return any;
    while (true) {
        const __global BVHNode* nd = &nodes[node];
        if (node_hit(nd, ro, inv, hit->t)) {
            uint count = as_uint(nd->bmax.w);
            uint first = as_uint(nd->bmin.w);
            if (count > 0u) {
                for (uint k = first; k < first + count; ++k) {
                    uint i = order[k];
                    any |= object_intersect(&objects[i], i, ro, rd, R(0.0), hit);
                }
            } else {
                /* Visit the child whose box starts nearer first; the other waits. */
                stack[sp++] = first + 1u;
                node = first;
                continue;
            }
        }
        if (sp == 0) break;
        node = stack[--sp];
    }
#else
    for (uint i = 0u; i < P->n_objects; ++i) any |= object_intersect(&objects[i], i, ro, rd, R(0.0), hit);
#endif
    return any;
}

inline bool scene_occluded(const __constant Params* P, const __global Object* objects,
                           const __global BVHNode* nodes, const __global uint* order, real3 ro,
                           real3 rd, real tmax) {
#if TESSERA_HAS_PLANE
    for (uint i = P->n_objects; i < P->n_objects + P->n_planes; ++i)
        if (object_occluded(&objects[i], ro, rd, R(0.0), tmax)) return true;
#endif
#if TESSERA_USE_BVH
    real3 inv = R(1.0) / rd;
    uint stack[BVH_STACK];
    int sp = 0;
    uint node = 0u;
    if (P->n_nodes == 0u) return false;
    while (true) {
        const __global BVHNode* nd = &nodes[node];
        if (node_hit(nd, ro, inv, tmax)) {
            uint count = as_uint(nd->bmax.w);
            uint first = as_uint(nd->bmin.w);
            if (count > 0u) {
                for (uint k = first; k < first + count; ++k)
                    if (object_occluded(&objects[order[k]], ro, rd, R(0.0), tmax)) return true;
            } else {
                stack[sp++] = first + 1u;
                node = first;
                continue;
            }
        }
        if (sp == 0) break;
        node = stack[--sp];
    }
#else
    for (uint i = 0u; i < P->n_objects; ++i)
        if (object_occluded(&objects[i], ro, rd, R(0.0), tmax)) return true;
#endif
    return false;
}

/* World-space unit normal at a hit, from the object-space point and surface part. */
inline real3 hit_normal(const __global Object* ob, const Hit* hit) {
    real3 n;
    switch (ob->type) {
#if TESSERA_HAS_SPHERE
        case SHAPE_SPHERE: n = sphere_normal(V3(ob->p0), hit->p_obj); break;
#endif
#if TESSERA_HAS_BOX
        case SHAPE_BOX: n = box_normal(hit->part); break;
#endif
#if TESSERA_HAS_CYLINDER
        case SHAPE_CYLINDER: n = cylinder_normal(hit->p_obj, hit->part); break;
#endif
#if TESSERA_HAS_CONE
        case SHAPE_CONE: n = cone_normal((real)ob->p0.x, (real)ob->p0.y, (real)ob->p0.z, hit->p_obj, hit->part); break;
#endif
        default: n = V3(ob->p0); break; /* plane: world normal */
    }
#if TESSERA_TRANSFORMS
    if (!(ob->flags & OBJ_IDENTITY) && ob->type != SHAPE_PLANE) n = xform_normal(ob, n);
#endif
    return normalize(n);
}
