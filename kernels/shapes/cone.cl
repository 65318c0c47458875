/* cone.cl: finite cone with its base disc of radius r at y0 and its apex at y1:
 * x^2 + z^2 = k^2 (y1 - y)^2 with k = r / (y1 - y0), y0 <= y <= y1; optional base cap.
 * part: 0 side, 1 base cap. Uses disc_hit from cylinder.cl. */

inline bool cone_intersect(real r, real y0, real y1, bool capped, real3 o, real3 d, real tmin,
                           real tmax, real* t_out, uint* part) {
    real best = tmax;
    uint p = 0u;
    real k = r / (y1 - y0);
    real k2 = k * k;
    real h0 = y1 - o.y; /* height below the apex at the origin */
    real a = d.x * d.x + d.z * d.z - k2 * d.y * d.y;
    real hb = o.x * d.x + o.z * d.z + k2 * h0 * d.y;
    real c = o.x * o.x + o.z * o.z - k2 * h0 * h0;
    real ts[2];
    int n = 0;
    /* The ray parallel to a generator (a ~ 0) meets the cone once: linear equation. */
    if (fabs(a) <= R(1e-12) * (d.x * d.x + d.z * d.z + k2 * d.y * d.y)) {
        if (hb != R(0.0)) {
            ts[0] = -c / (R(2.0) * hb);
            n = 1;
        }
    } else {
        real disc = hb * hb - a * c;
        real t0, t1;
        if (solve_quadratic(a, hb, c, disc, &t0, &t1)) {
            ts[0] = t0;
            ts[1] = t1;
            n = 2;
        }
    }
    for (int i = 0; i < n; ++i) {
        real t = ts[i];
        real y = o.y + t * d.y;
        /* The lower nappe only, between base and apex. */
        if (t > tmin && t < best && y >= y0 && y <= y1) {
            best = t;
            p = 0u;
            break;
        }
    }
    if (capped) disc_hit(y0, r, o, d, tmin, &best, &p, 1u);
    if (best >= tmax) return false;
    *t_out = best;
    *part = p;
    return true;
}

inline real3 cone_normal(real r, real y0, real y1, real3 p, uint part) {
    if (part == 1u) return (real3)(R(0.0), R(-1.0), R(0.0));
    real k = r / (y1 - y0);
    /* Gradient of x^2 + z^2 - k^2 (y1 - y)^2; at the apex it vanishes: use the axis. */
    real3 n = (real3)(p.x, k * k * (y1 - p.y), p.z);
    if (dot(n, n) == R(0.0)) return (real3)(R(0.0), R(1.0), R(0.0));
    return n;
}
