/* lights.cl: direction, distance and unshadowed intensity factor of one (uniform) light at
 * each lane's point. */

/* Returns f_att times the spot factor per lane (1 for directional lights); *L: unit vector
 * to the light; *dist: distance to it (REAL_MAX for directional lights). */
inline vreal light_sample(const __global Light* lt, v3 p, v3* L, vreal* dist) {
#if TESSERA_HAS_DIRECTIONAL
    if (lt->type == LIGHT_DIRECTIONAL) {
        *L = v3_splat(lt->pos);
        *dist = VR(REAL_MAX);
        return VR(1.0);
    }
#endif
    v3 to = v3_sub(v3_splat(lt->pos), p);
    vreal d = sqrt(v3_dot(to, to));
    *L = v3_scale(to, VR(1.0) / d);
    *dist = d;
    /* f_att = min(1, 1 / (c1 + c2 d + c3 d^2)); a zero denominator means no attenuation. */
    vreal den = VR(lt->atten.x) + VR(lt->atten.y) * d + VR(lt->atten.z) * d * d;
    vreal f = select(VR(1.0), fmin(VR(1.0), VR(1.0) / den), den > VR(0.0));
#if TESSERA_HAS_SPOT
    if (lt->type == LIGHT_SPOT) {
        /* x: angle between the spot axis and the ray from the light to the point. */
        vreal x = acos(clamp(-v3_dot(v3_splat(lt->spot), *L), VR(-1.0), VR(1.0)));
        real outer = lt->spot.w, inner = lt->spot2.x, pen = lt->spot2.y;
        vreal u = (x - VR(inner)) / VR(pen);
        vreal smooth = VR(1.0) - (VR(3.0) * u * u - VR(2.0) * u * u * u);
        f = select(f, f * smooth, x > VR(inner));
        f = select(f, VR(0.0), x > VR(outer));
    }
#endif
    return f;
}
