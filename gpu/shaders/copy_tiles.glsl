#version 430
// Tiles that do not update at this step copy the parent's NNF (paper §5.3.2, tile skipping).
// Every step writes a fresh NNF set entirely (search on active tiles + this copy on the others),
// so no tile keeps stale data from an earlier use of the buffer.
#include "tiles.glsl"
layout(local_size_x = LOCAL) in;

layout(std430, binding = 0) readonly buffer ParentNnf { int parent_nnf[]; };      // (F, N)
layout(std430, binding = 1) readonly buffer ParentDepth { float parent_depth[]; }; // (F, N)
layout(std430, binding = 2) writeonly buffer OutNnf { int out_nnf[]; };
layout(std430, binding = 3) writeonly buffer OutDepth { float out_depth[]; };

void main() {
    int x, y;
    if (!tile_pixel(x, y)) return;
    int g = int(gl_WorkGroupID.z) * u_w * u_h + y * u_w + x;
    out_nnf[g] = parent_nnf[g];
    out_depth[g] = parent_depth[g];
}
