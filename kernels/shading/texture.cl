/* texture.cl: per-shape texture coordinates (u, v) in [0, 1)^2 following the Brown CS1230
 * convention (docs/textures.md gives the formulas), computed in object space when a hit is
 * accepted, and the per-lane texel lookup. */

#define TEX_PI R(3.14159265358979323846)

/* u from the angle around the y axis, shared by sphere, cylinder and cone sides. */
inline vreal angle_u(vreal x, vreal z) {
    vreal theta = atan2(z, x);
    return select(VR(1.0) - theta / VR(2.0 * TEX_PI), -theta / VR(2.0 * TEX_PI), theta < VR(0.0));
}

/* (u, v) at object-space point p with object-space normal n (which face or cap). */
inline void texture_uv(const __global Object* ob, v3 p, v3 n, vreal* u_out, vreal* v_out) {
    vreal u = VR(0.0), v = VR(0.0);
    switch (ob->type) {
        case SHAPE_SPHERE: {
            vreal r = VR(ob->p0.w);
            vreal qx = (p.x - VR(ob->p0.x)) / r, qy = (p.y - VR(ob->p0.y)) / r, qz = (p.z - VR(ob->p0.z)) / r;
            u = angle_u(qx, qz);
            v = asin(clamp(qy, VR(-1.0), VR(1.0))) / VR(TEX_PI) + VR(0.5);
            break;
        }
        case SHAPE_BOX: {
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
            break;
        }
        case SHAPE_CYLINDER:
        case SHAPE_CONE: {
            real r = ob->p0.x, y0 = ob->p0.y, y1 = ob->p0.z;
            vmask cap = (n.x == VR(0.0)) & (n.z == VR(0.0)) & (fabs(n.y) == VR(1.0)) &
                        ((p.y == VR(y0)) | (p.y == VR(y1)) | (n.y < VR(0.0)));
            vreal us = angle_u(p.x, p.z);
            vreal vs = clamp((p.y - VR(y0)) / VR(y1 - y0), VR(0.0), VR(1.0));
            vreal uc = clamp(VR(0.5) + p.x / VR(2.0 * r), VR(0.0), VR(1.0));
            vreal vc = clamp(select(VR(0.5) + p.z / VR(2.0 * r), VR(0.5) - p.z / VR(2.0 * r), n.y > VR(0.0)),
                             VR(0.0), VR(1.0));
            u = select(us, uc, cap);
            v = select(vs, vc, cap);
            break;
        }
        default: { /* plane: its tangent frame; the host stores u, v as affine maps of the
                    * normalized world point in m0, m1 (offsets reduced by the period) */
            u = VR(ob->m0.x) * p.x + VR(ob->m0.y) * p.y + VR(ob->m0.z) * p.z + VR(ob->m0.w);
            v = VR(ob->m1.x) * p.x + VR(ob->m1.y) * p.y + VR(ob->m1.z) * p.z + VR(ob->m1.w);
            break;
        }
    }
    *u_out = u;
    *v_out = v;
}

inline float4 texel_at(const __global float4* texels, const __global TextureInfo* ti, int ix, int iy) {
    ix = clamp(ix, 0, (int)ti->width - 1);
    iy = clamp(iy, 0, (int)ti->height - 1);
    return texels[ti->offset + (uint)iy * ti->width + (uint)ix];
}

/* Texel colour of one lane at (u, v) with the material's repeat (docs/textures.md):
 * nearest: col = floor(U w) mod w, row = h - 1 - (floor(V h) mod h); bilinear between the
 * four nearest texel centres (counted from the bottom), wrapping; bilinear-corner (the
 * CS1230 course's) between texels x0 = floor(U w), x0 + 1 and rows floor((1 - V) h), + 1
 * from the top, wrapping. */
inline int wrap_index(real x, int n) {
    int i = (int)(x - floor(x / (real)n) * (real)n);
    return i >= n ? i - n : (i < 0 ? i + n : i);
}

inline float4 texture_lookup(const __global Material* m, const __global float4* texels,
                             const __global TextureInfo* infos, real u, real v) {
    const __global TextureInfo* ti = &infos[m->texture];
    int w = (int)ti->width, h = (int)ti->height;
    real U = u * (real)m->tex.x, V = v * (real)m->tex.y;
    if (m->tex_filter == 0)
        return texel_at(texels, ti, wrap_index(floor(U * (real)w), w), h - 1 - wrap_index(floor(V * (real)h), h));
    real x, y, x0, y0;
    float fx, fy;
    int c0, c1, r0, r1;
    if (m->tex_filter == 1) { /* texel centres at integer x, y (y from the bottom) */
        x = U * (real)w - R(0.5);
        y = V * (real)h - R(0.5);
        x0 = floor(x);
        y0 = floor(y);
        fx = (float)(x - x0);
        fy = (float)(y - y0);
        c0 = wrap_index(x0, w);
        c1 = wrap_index(x0 + R(1.0), w);
        r0 = h - 1 - wrap_index(y0, h);
        r1 = h - 1 - wrap_index(y0 + R(1.0), h);
    } else { /* the course's: texel corners on the grid, x = U w, y = (1 - V) h from the top */
        x = U * (real)w;
        y = (R(1.0) - V) * (real)h;
        x0 = floor(x);
        y0 = floor(y);
        fx = (float)(x - x0);
        fy = (float)(y - y0);
        c0 = wrap_index(x0, w);
        c1 = wrap_index(x0 + R(1.0), w);
        r0 = wrap_index(y0, h);
        r1 = wrap_index(y0 + R(1.0), h);
    }
    float4 a = texel_at(texels, ti, c0, r0), b = texel_at(texels, ti, c1, r0);
    float4 c = texel_at(texels, ti, c0, r1), d = texel_at(texels, ti, c1, r1);
    return (1.0f - fx) * (1.0f - fy) * a + fx * (1.0f - fy) * b + (1.0f - fx) * fy * c + fx * fy * d;
}
