// Tile addressing of the search and copy passes: flat work group b (dispatch.glsl) of layer z
// handles block b % u_blocks of the listed tile b / u_blocks; one invocation per pixel of the tile.
#include "dispatch.glsl"
layout(std430, binding = 5) readonly buffer Tiles { int tiles[]; };  // flat tile indices ty * n_tx + tx

uniform int u_w;
uniform int u_h;
uniform int u_tile;
uniform int u_n_tx;
uniform int u_tile_offset;  // first listed tile of this dispatch
uniform int u_blocks;       // work groups per tile: ceil(tile^2 / LOCAL)
uniform int u_count;        // listed tiles of this dispatch

// pixel (x, y) of this invocation; false outside the image
bool tile_pixel(out int x, out int y) {
    int g = flat_group();
    if (g >= u_count * u_blocks) return false;
    int t = tiles[u_tile_offset + g / u_blocks];
    int j = (g % u_blocks) * LOCAL + int(gl_LocalInvocationID.x);
    if (j >= u_tile * u_tile) return false;
    int ty = t / u_n_tx;
    int tx = t - ty * u_n_tx;
    y = ty * u_tile + j / u_tile;
    x = tx * u_tile + j % u_tile;
    return x < u_w && y < u_h;
}
