// The depth steps of surface and solid fragments, shared by the rasterizer path
// (voxelize.frag.glsl) and the compute scan (voxelize_scan.comp.glsl; gl.shader_source
// includes it) so that both apply raster_cpu's rules in the same order and arithmetic.
// Needs: uniform int u_depth; uniform float u_eye_ratio; defines SOLID and FITTED.
//
// w: the triangle's plane at the pixel centre, in slices (projective depth on perspective
// grids). range: the column's (near, far) in base slices (FITTED only; empty columns have
// far <= near). Returns false when the fragment sets nothing; else w is in [-1, D + 1].
bool slice_depth(inout float w, vec2 range) {
    // A sliver's depth plane can overflow: drop non-finite depths (the CPU backend's
    // zero-area triangles cover nothing, and slivers are tie cases for the comparison).
    if (isnan(w) || isinf(w)) return false;
    if (u_eye_ratio != 1.0) {
        // w is projective depth (affine in the image); map it to eye-linear slices.
        float t = w / float(u_depth);
        float denominator = 1.0 - t * (1.0 - u_eye_ratio);
        w = denominator > 0.0 ? float(u_depth) * u_eye_ratio * t / denominator : float(u_depth) + 1.0;
    }
#if FITTED
    if (!(range.y > range.x)) return false;   // an empty column takes no fragment
#if !SOLID
    if (w < 0.0 || w > float(u_depth)) return false;   // the base grid's test, before the remap
#endif
    // Every fragment the range was fitted to lies in [near, far]; only rounding leaves it.
    w = clamp(float(u_depth) * (w - range.x) / (range.y - range.x), 0.0, float(u_depth));
#endif
    // Clamp before int conversion: geometry far outside the grid must not overflow.
    w = clamp(w, -1.0, float(u_depth) + 1.0);
    return true;
}
