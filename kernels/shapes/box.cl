/* box.cl: ray-box (axis-aligned in object space) intersection by slabs. */

/* Nearest face hit in (tmin, tmax). part: 0..5 = -x, +x, -y, +y, -z, +z face. */
inline bool box_intersect(real3 bmin, real3 bmax, real3 o, real3 d, real tmin, real tmax,
                          real* t_out, uint* part) {
    real3 inv = R(1.0) / d;
    real3 ta = (bmin - o) * inv;
    real3 tb = (bmax - o) * inv;
    /* fmin/fmax drop the NaN of 0 * inf (origin on a slab plane, ray parallel to it). */
    real3 tn = fmin(ta, tb);
    real3 tf = fmax(ta, tb);
    real t_near = fmax(fmax(tn.x, tn.y), tn.z);
    real t_far = fmin(fmin(tf.x, tf.y), tf.z);
    if (t_near > t_far) return false;
    /* Entering face if it is ahead, else the exit face (ray starts inside). */
    real t;
    int axis;
    bool entering = t_near > tmin;
    if (entering) {
        t = t_near;
        axis = (t_near == tn.x) ? 0 : ((t_near == tn.y) ? 1 : 2);
    } else {
        t = t_far;
        axis = (t_far == tf.x) ? 0 : ((t_far == tf.y) ? 1 : 2);
    }
    if (t <= tmin || t >= tmax) return false;
    /* Which side of the slab: entering through the min face when d > 0 along the axis. */
    real da = axis == 0 ? d.x : (axis == 1 ? d.y : d.z);
    bool positive_face = entering ? (da < R(0.0)) : (da > R(0.0));
    *t_out = t;
    *part = (uint)(2 * axis + (positive_face ? 1 : 0));
    return true;
}

inline real3 box_normal(uint part) {
    real s = (part & 1u) ? R(1.0) : R(-1.0);
    uint axis = part >> 1;
    return (real3)(axis == 0u ? s : R(0.0), axis == 1u ? s : R(0.0), axis == 2u ? s : R(0.0));
}
