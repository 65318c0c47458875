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
            vreal qx = (p.x - VR(ob->p0.x)) / VR(ob->p1.x - ob->p0.x);
            vreal qy = (p.y - VR(ob->p0.y)) / VR(ob->p1.y - ob->p0.y);
            vreal qz = (p.z - VR(ob->p0.z)) / VR(ob->p1.z - ob->p0.z);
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
            vreal us = angle_u(p.x, p.z), vs = (p.y - VR(y0)) / VR(y1 - y0);
            vreal uc = (p.x + VR(r)) / VR(2.0 * r);
            vreal vc = select((p.z + VR(r)) / VR(2.0 * r), (VR(r) - p.z) / VR(2.0 * r), n.y > VR(0.0));
            u = select(us, uc, cap);
            v = select(vs, vc, cap);
            break;
        }
        default: { /* plane: world x and z, repeating every unit */
            u = p.x - floor(p.x);
            v = p.z - floor(p.z);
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

/* Texel colour of one lane at (u, v) with the material's repeat; v = 0 is the bottom row. */
inline float4 texture_lookup(const __global Material* m, const __global float4* texels,
                             const __global TextureInfo* infos, real u, real v) {
    const __global TextureInfo* ti = &infos[m->texture];
    real su = u * m->tex.x, sv = v * m->tex.y;
    su = su - floor(su);
    sv = sv - floor(sv);
    real w = (real)ti->width, h = (real)ti->height;
    if (m->tex_filter == 0) return texel_at(texels, ti, (int)floor(su * w), (int)floor((R(1.0) - sv) * h));
    /* Bilinear between the four nearest texel centres, wrapping at the edges. */
    real fx = su * w - R(0.5), fy = (R(1.0) - sv) * h - R(0.5);
    real x0 = floor(fx), y0 = floor(fy);
    float ax = (float)(fx - x0), ay = (float)(fy - y0);
    int W_ = (int)ti->width, H_ = (int)ti->height;
    int ix0 = ((int)x0 % W_ + W_) % W_, iy0 = ((int)y0 % H_ + H_) % H_;
    int ix1 = (ix0 + 1) % W_, iy1 = (iy0 + 1) % H_;
    float4 c00 = texel_at(texels, ti, ix0, iy0), c10 = texel_at(texels, ti, ix1, iy0);
    float4 c01 = texel_at(texels, ti, ix0, iy1), c11 = texel_at(texels, ti, ix1, iy1);
    return mix(mix(c00, c10, ax), mix(c01, c11, ax), ay);
}
