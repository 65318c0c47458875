/* plane.cl: infinite two-sided plane n.x = dist, stored in world (camera-relative) space. */

inline bool plane_intersect(real3 n, real dist, real3 o, real3 d, real tmin, real tmax,
                            real* t_out) {
    real dn = dot(n, d);
    if (dn == R(0.0)) return false; /* parallel: never hit (grazing along the plane) */
    real t = (dist - dot(n, o)) / dn;
    if (t <= tmin || t >= tmax) return false;
    *t_out = t;
    return true;
}
