/* box.cl: ray-box (axis-aligned in object space) intersection by slabs, for a packet. */

/* Nearest face hit in (0, tmax) per lane; *n_out: the face's outward normal. */
inline vmask box_intersect(float4 lo4, float4 hi4, v3 o, v3 d, vreal tmax, vreal* t_out, v3* n_out) {
    v3 inv = v3_make(VR(1.0) / d.x, VR(1.0) / d.y, VR(1.0) / d.z);
    vreal ax = (VR(lo4.x) - o.x) * inv.x, bx = (VR(hi4.x) - o.x) * inv.x;
    vreal ay = (VR(lo4.y) - o.y) * inv.y, by = (VR(hi4.y) - o.y) * inv.y;
    vreal az = (VR(lo4.z) - o.z) * inv.z, bz = (VR(hi4.z) - o.z) * inv.z;
    /* fmin/fmax drop the NaN of 0 * inf (origin on a slab plane, ray parallel to it). */
    vreal nx = fmin(ax, bx), ny = fmin(ay, by), nz = fmin(az, bz);
    vreal fx = fmax(ax, bx), fy = fmax(ay, by), fz = fmax(az, bz);
    vreal t_near = fmax(fmax(nx, ny), nz);
    vreal t_far = fmin(fmin(fx, fy), fz);
    /* The entering face if it is ahead, else the exit face (ray starts inside). */
    vmask entering = t_near > VR(0.0);
    vreal t = select(t_far, t_near, entering);
    vmask ok = (t_near <= t_far) & (t > VR(0.0)) & (t < tmax);
    /* Axis of the face: the slab whose entry (or exit) distance is t. */
    vmask on_x = select(fx == t, nx == t, entering);
    vmask on_y = select(fy == t, ny == t, entering) & ~on_x;
    vmask on_z = ~(on_x | on_y);
    /* Outward: against d when entering, along d when leaving. */
    vreal sx = select(select(VR(1.0), VR(-1.0), d.x < VR(0.0)), select(VR(-1.0), VR(1.0), d.x < VR(0.0)), entering);
    vreal sy = select(select(VR(1.0), VR(-1.0), d.y < VR(0.0)), select(VR(-1.0), VR(1.0), d.y < VR(0.0)), entering);
    vreal sz = select(select(VR(1.0), VR(-1.0), d.z < VR(0.0)), select(VR(-1.0), VR(1.0), d.z < VR(0.0)), entering);
    *n_out = v3_make(select(VR(0.0), sx, on_x), select(VR(0.0), sy, on_y), select(VR(0.0), sz, on_z));
    *t_out = t;
    return ok;
}

/* (u, v) at object-space point p with normal n (which face; docs/textures.md). */
inline void box_uv(const __global Object* ob, v3 p, v3 n, vreal* u_out, vreal* v_out) {
    vreal u, v;
    /* 0..1 across the box on each axis; the face from the normal. */
    vreal qx = clamp((p.x - VR(ob->p0.x)) / VR(ob->p1.x - ob->p0.x), VR(0.0), VR(1.0));
    vreal qy = clamp((p.y - VR(ob->p0.y)) / VR(ob->p1.y - ob->p0.y), VR(0.0), VR(1.0));
    vreal qz = clamp((p.z - VR(ob->p0.z)) / VR(ob->p1.z - ob->p0.z), VR(0.0), VR(1.0));
    vmask fx = n.x != VR(0.0), fy = n.y != VR(0.0);
    vmask pos = (n.x > VR(0.0)) | (n.y > VR(0.0)) | (n.z > VR(0.0));
    /* x faces: u along -z (+x) or +z (-x); y faces: u along x, v along -z (+y) or +z
     * (-y); z faces: u along x (+z) or -x (-z); v up the face. */
    vreal ux = select(qz, VR(1.0) - qz, pos), vx = qy;
    vreal uy = qx, vy = select(qz, VR(1.0) - qz, pos);
    vreal uz = select(VR(1.0) - qx, qx, pos), vz = qy;
    u = select(select(uz, uy, fy), ux, fx);
    v = select(select(vz, vy, fy), vx, fx);
    *u_out = u;
    *v_out = v;
}

/* The entry points dispatch.cl calls for this shape (kernels/shapes/dispatch.cl: every
 * shape has shape_<name>_hit and shape_<name>_occluded with these parameters): */
inline vmask shape_box_hit(const __global Object* ob, const __global BVHNode* nodes,
                     const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax,
                     vreal* t, v3* n, bool* closed, vreal* u, vreal* v) {
    return box_intersect(ob->p0, ob->p1, o, d, tmax, t, n);
}

inline vmask shape_box_occluded(const __global Object* ob, const __global BVHNode* nodes,
                          const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax) {
    vreal t;
    v3 n;
    return box_intersect(ob->p0, ob->p1, o, d, tmax, &t, &n);
}

inline void shape_box_uv(const __global Object* ob, v3 p, v3 n, vreal* u, vreal* v) { box_uv(ob, p, n, u, v); }
