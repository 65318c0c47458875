/* texture.cl: per-shape texture coordinates (u, v) in [0, 1)^2 following the Brown CS1230
 * convention (docs/textures.md gives the formulas), computed in object space when a hit is
 * accepted (each shape's <shape>_uv in its own .cl file, called from the cases generated
 * from the registry, tessera/shapes/), and the per-lane texel lookup. */

/* (u, v) at object-space point p with object-space normal n (which face or cap). */
inline void texture_uv(const __global Object* ob, v3 p, v3 n, vreal* u_out, vreal* v_out) {
    vreal u = VR(0.0), v = VR(0.0);
    switch (ob->type) {
/* @shape-uv */
        default: break; /* the mesh: its (u, v) come from its triangles (dispatch.cl) */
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
