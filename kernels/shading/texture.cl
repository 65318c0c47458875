/* texture.cl: per-shape texture coordinates (u, v) in [0, 1)^2 following the Brown CS1230
 * convention (docs/textures.md gives the formulas) and the texel lookup. */

#define TEX_PI R(3.14159265358979323846)

/* u from the angle around the y axis, shared by sphere, cylinder and cone sides. */
inline real angle_u(real x, real z) {
    real theta = atan2(z, x);
    real u = (theta < R(0.0)) ? -theta / (R(2.0) * TEX_PI) : R(1.0) - theta / (R(2.0) * TEX_PI);
    return u;
}

inline real2 texture_uv(const __global Object* ob, const Hit* hit) {
    real3 p = hit->p_obj;
    real u = R(0.0), v = R(0.0);
    switch (ob->type) {
        case SHAPE_SPHERE: {
            real3 q = (p - V3(ob->p0)) / (real)ob->p0.w;
            u = angle_u(q.x, q.z);
            v = asin(clamp(q.y, R(-1.0), R(1.0))) / TEX_PI + R(0.5);
            break;
        }
        case SHAPE_BOX: {
            real3 lo = V3(ob->p0), hi = V3(ob->p1);
            real3 q = (p - lo) / (hi - lo); /* 0..1 across the box */
            switch (hit->part) {
                case 0u: u = q.z; v = q.y; break;          /* -x */
                case 1u: u = R(1.0) - q.z; v = q.y; break; /* +x */
                case 2u: u = q.x; v = q.z; break;          /* -y */
                case 3u: u = q.x; v = R(1.0) - q.z; break; /* +y */
                case 4u: u = R(1.0) - q.x; v = q.y; break; /* -z */
                default: u = q.x; v = q.y; break;          /* +z */
            }
            break;
        }
        case SHAPE_CYLINDER:
        case SHAPE_CONE: {
            real r = (real)ob->p0.x, y0 = (real)ob->p0.y, y1 = (real)ob->p0.z;
            if (hit->part == 0u) {
                u = angle_u(p.x, p.z);
                v = (p.y - y0) / (y1 - y0);
            } else if (hit->part == 1u) { /* bottom cap */
                u = (p.x + r) / (R(2.0) * r);
                v = (p.z + r) / (R(2.0) * r);
            } else { /* top cap */
                u = (p.x + r) / (R(2.0) * r);
                v = (r - p.z) / (R(2.0) * r);
            }
            break;
        }
        default: { /* plane: planar projection on the world axes most aligned with it */
            u = p.x - floor(p.x);
            v = p.z - floor(p.z);
            break;
        }
    }
    return (real2)(u, v);
}

inline real3 texel(const __global float4* texels, const __global TextureInfo* ti, int ix, int iy) {
    ix = clamp(ix, 0, (int)ti->width - 1);
    iy = clamp(iy, 0, (int)ti->height - 1);
    return V3(texels[ti->offset + (uint)iy * ti->width + (uint)ix]);
}

/* Texel colour at (u, v) with the material's repeat; v = 0 is the bottom row of the image. */
inline real3 texture_lookup(const __global Material* m, const __global float4* texels,
                            const __global TextureInfo* infos, real2 uv) {
    const __global TextureInfo* ti = &infos[m->texture];
    real su = uv.x * (real)m->tex.x, sv = uv.y * (real)m->tex.y;
    su = su - floor(su);
    sv = sv - floor(sv);
    real w = (real)ti->width, h = (real)ti->height;
    if (m->tex_filter == 0) {
        int ix = (int)floor(su * w);
        int iy = (int)floor((R(1.0) - sv) * h);
        return texel(texels, ti, ix, iy);
    }
    /* Bilinear between the four nearest texel centres, wrapping at the edges. */
    real fx = su * w - R(0.5), fy = (R(1.0) - sv) * h - R(0.5);
    real x0 = floor(fx), y0 = floor(fy);
    real ax = fx - x0, ay = fy - y0;
    int ix0 = (int)x0, iy0 = (int)y0;
    int W = (int)ti->width, H = (int)ti->height;
    int ix1 = (ix0 + 1) % W, iy1 = (iy0 + 1) % H;
    ix0 = (ix0 + W) % W;
    iy0 = (iy0 + H) % H;
    real3 c00 = texel(texels, ti, ix0, iy0), c10 = texel(texels, ti, ix1, iy0);
    real3 c01 = texel(texels, ti, ix0, iy1), c11 = texel(texels, ti, ix1, iy1);
    return mix(mix(c00, c10, ax), mix(c01, c11, ax), ay);
}
