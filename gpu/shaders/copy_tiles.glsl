#version 430
// Tiles that do not update at this step copy the parent's NNF (paper §5.2, tile skipping) and,
// with IMAGE, the parent's shaded image and layer picks (z = 0 only): such a tile shows the image
// it showed at the parent, as in the CPU executor (gpu/warp.py).
// Every step writes a fresh set entirely (search and shade on active tiles + this copy on the
// others), so no tile keeps stale data from an earlier use of the buffer.
#include "tiles.glsl"
layout(local_size_x = LOCAL) in;

#if IMAGE
layout(std430, binding = 0) readonly buffer ParentRgba { vec4 parent_rgba[]; };   // (N,)
layout(std430, binding = 1) readonly buffer ParentPick { ivec2 parent_pick[]; };  // (N,)
layout(std430, binding = 2) writeonly buffer OutRgba { vec4 out_rgba[]; };
layout(std430, binding = 3) writeonly buffer OutPick { ivec2 out_pick[]; };
#else
layout(std430, binding = 0) readonly buffer ParentNnf { int parent_nnf[]; };      // (F, N)
layout(std430, binding = 1) readonly buffer ParentDepth { float parent_depth[]; }; // (F, N)
layout(std430, binding = 2) writeonly buffer OutNnf { int out_nnf[]; };
layout(std430, binding = 3) writeonly buffer OutDepth { float out_depth[]; };
#endif

void main() {
    int x, y;
    if (!tile_pixel(x, y)) return;
    int g = int(gl_WorkGroupID.z) * u_w * u_h + y * u_w + x;
#if IMAGE
    out_rgba[g] = parent_rgba[g];
    out_pick[g] = parent_pick[g];
#else
    out_nnf[g] = parent_nnf[g];
    out_depth[g] = parent_depth[g];
#endif
}
