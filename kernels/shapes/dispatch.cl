/* dispatch.cl: the one switch over shape types (its cases are generated from the registry,
 * tessera/shapes/, at the markers by device/program.py: one case per shape calling the
 * entry points its .cl file defines, shape_<name>_hit and shape_<name>_occluded), and the scene walk (BVH or brute force
 * over the bounded objects; planes apart) for closest hit and any hit, per packet. The
 * object is the same for every lane, so the switch is a uniform branch. */

/* The hit record before any object is tested: no hit on every lane. */
inline Hit no_hit(void) {
    Hit hit;
    hit.t = VR(REAL_MAX);
    hit.mat = VM(0);
    hit.n = v3_make(VR(0.0), VR(0.0), VR(1.0));
    hit.closed = VM(0);
    hit.prio = VM(0x7fffffff);
#if TESSERA_TEXTURES
    hit.u = VR(0.0);
    hit.v = VR(0.0);
#endif
    return hit;
}

/* Intersect one object with the active lanes; where it is nearer, record the hit. An
 * exact tie in t goes to the lower ``prio`` (see object_prio), so the image does not
 * depend on the order the BVH visits objects in. */
inline void object_intersect(const __global Object* ob, int prio, const __global BVHNode* nodes,
                             const __global float4* geom, v3 ro, v3 rd, vmask active, Hit* hit) {
    v3 o = ro, d = rd;
#if TESSERA_TRANSFORMS
    bool xf = !(ob->flags & OBJ_IDENTITY);
    if (xf) {
        o = xform_point(ob, ro);
        d = xform_vector(ob, rd);
    }
#endif
    vreal t = hit->t;
    vreal tmax = nextafter(hit->t, VR(REAL_MAX)); /* ties reach the priority test */
    v3 n = v3_make(VR(0.0), VR(0.0), VR(0.0));
    vmask ok = VM(0);
    bool closed = true;
    vreal mu = VR(0.0), mv = VR(0.0); /* (u, v) a shape's hit gives itself (the mesh's) */
    switch (ob->type) {
/* @shape-cases intersect */
        default: break;
    }
    ok &= active & ((t < hit->t) | (VM(prio) < hit->prio));
    if (!any(ok)) return;
    /* Build the hit record once the object is known to be nearer for some lanes. */
    v3 p_obj = v3_madd(o, d, t);
/* @shape-normals */
#if TESSERA_TEXTURES
    vreal u, v;
#if TESSERA_HAS_MESH
    if (ob->type == SHAPE_MESH) {
        u = mu;
        v = mv;
    } else
#endif
        texture_uv(ob, p_obj, n, &u, &v);
    hit->u = select(hit->u, u, ok);
    hit->v = select(hit->v, v, ok);
#endif
#if TESSERA_TRANSFORMS
    if (xf) n = xform_normal(ob, n);
#endif
    hit->t = select(hit->t, t, ok);
    hit->mat = select(hit->mat, VM((int)ob->material), ok);
    hit->n = v3_select(hit->n, n, ok);
    hit->closed = select(hit->closed, VM(closed ? -1 : 0), ok);
    hit->prio = select(hit->prio, VM(prio), ok);
}

/* Any hit in (0, tmax) for the active lanes: shadow rays. */
inline vmask object_occluded(const __global Object* ob, const __global BVHNode* nodes,
                             const __global float4* geom, v3 ro, v3 rd, vreal tmax, vmask active) {
    v3 o = ro, d = rd;
#if TESSERA_TRANSFORMS
    if (!(ob->flags & OBJ_IDENTITY)) {
        o = xform_point(ob, ro);
        d = xform_vector(ob, rd);
    }
#endif
    vmask ok = VM(0);
    switch (ob->type) {
/* @shape-cases occluded */
        default: break;
    }
    return ok & active;
}


/* Tie priority of object slot i: planes first, then the bounded objects in slot order,
 * the order of a brute-force loop (so BVH on and off give the same image). */
inline int object_prio(const __constant Params* P, uint i) {
    return (int)(i >= P->n_objects ? i - P->n_objects : i + P->n_planes);
}

/* Closest hit over the whole scene. Objects [0, n_objects) are bounded (BVH order when the
 * BVH is on), [n_objects, n_objects + n_planes) are planes. */
inline void scene_intersect(const __constant Params* P, const __global Object* objects,
                            const __global BVHNode* nodes, const __global uint* order,
                            const __global float4* geom, v3 ro, v3 rd, vmask active, Hit* hit) {
#if TESSERA_HAS_PLANE
    for (uint i = P->n_objects; i < P->n_objects + P->n_planes; ++i)
        object_intersect(&objects[i], object_prio(P, i), nodes, geom, ro, rd, active, hit);
#endif
#if TESSERA_USE_BVH
    if (P->n_nodes == 0u) { /* the generic variant on a scene compiled without a BVH */
        for (uint i = 0u; i < P->n_objects; ++i) object_intersect(&objects[i], object_prio(P, i), nodes, geom, ro, rd, active, hit);
        return;
    }
    v3 inv = safe_inverse(rd);
#if TESSERA_BVH_WIDTH > 2
    WideStack st;
    wide_start(&st, 0u, ro, inv, active);
    uint node, count;
    while (wide_pop(&st, hit->t, active, &node, &count)) {
        if (count == 0u) {
            wide_push(&st, nodes, node, ro, inv, hit->t, active);
            continue;
        }
        for (uint k = node; k < node + count; ++k)
            object_intersect(&objects[order[k]], object_prio(P, order[k]), nodes, geom, ro, rd, active, hit);
    }
#else
    uint signs = packet_dir_signs(rd, active);
    real os[3];
    bool uo = uniform_origin(ro, active, os);
    uint stack[BVH_STACK];
    int sp = 0;
    uint node = 0u;
    while (true) {
        const __global BVHNode* nd = &nodes[node];
        if (any(node_hit_from(nd, uo, os, ro, inv, hit->t, active))) {
            uint count = NODE_COUNT(nd);
            uint first = NODE_FIRST(nd);
            if (count > 0u) {
                for (uint k = first; k < first + count; ++k)
                    object_intersect(&objects[order[k]], object_prio(P, order[k]), nodes, geom, ro, rd, active, hit);
            } else {
                /* Near child first: hits found there shrink hit->t and cull the far one. */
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
#else
    for (uint i = 0u; i < P->n_objects; ++i) object_intersect(&objects[i], object_prio(P, i), nodes, geom, ro, rd, active, hit);
#endif
}

/* Lanes whose ray (ro, rd) is blocked in (0, tmax); stops once every active lane is. */
inline vmask scene_occluded(const __constant Params* P, const __global Object* objects,
                            const __global BVHNode* nodes, const __global uint* order,
                            const __global float4* geom, v3 ro, v3 rd, vreal tmax, vmask active) {
    vmask occ = VM(0);
#if TESSERA_HAS_PLANE
    for (uint i = P->n_objects; i < P->n_objects + P->n_planes; ++i) {
        occ |= object_occluded(&objects[i], nodes, geom, ro, rd, tmax, active & ~occ);
        if (!any(active & ~occ)) return occ;
    }
#endif
#if TESSERA_USE_BVH
    if (P->n_nodes == 0u) {
        for (uint i = 0u; i < P->n_objects; ++i) {
            occ |= object_occluded(&objects[i], nodes, geom, ro, rd, tmax, active & ~occ);
            if (!any(active & ~occ)) return occ;
        }
        return occ;
    }
    v3 inv = safe_inverse(rd);
#if TESSERA_BVH_WIDTH > 2
    WideStack st;
    wide_start(&st, 0u, ro, inv, active);
    uint node, count;
    while (wide_pop(&st, tmax, active & ~occ, &node, &count)) {
        if (count == 0u) {
            wide_push(&st, nodes, node, ro, inv, tmax, active & ~occ);
            continue;
        }
        for (uint k = node; k < node + count; ++k) {
            occ |= object_occluded(&objects[order[k]], nodes, geom, ro, rd, tmax, active & ~occ);
            if (!any(active & ~occ)) return occ;
        }
    }
#else
    uint signs = packet_dir_signs(rd, active);
    real os[3];
    bool uo = uniform_origin(ro, active, os);
    uint stack[BVH_STACK];
    int sp = 0;
    uint node = 0u;
    while (true) {
        const __global BVHNode* nd = &nodes[node];
        if (any(node_hit_from(nd, uo, os, ro, inv, tmax, active & ~occ))) {
            uint count = NODE_COUNT(nd);
            uint first = NODE_FIRST(nd);
            if (count > 0u) {
                for (uint k = first; k < first + count; ++k) {
                    occ |= object_occluded(&objects[order[k]], nodes, geom, ro, rd, tmax, active & ~occ);
                    if (!any(active & ~occ)) return occ;
                }
            } else {
                /* Near child first: occluders next to the surface are met soonest. */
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
#else
    for (uint i = 0u; i < P->n_objects; ++i) {
        occ |= object_occluded(&objects[i], nodes, geom, ro, rd, tmax, active & ~occ);
        if (!any(active & ~occ)) return occ;
    }
#endif
    return occ;
}
