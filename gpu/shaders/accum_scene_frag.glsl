#version 430
// Accumulation-buffer competitor: Lambert shading of one pass like planner/shading.py `shade`:
// radiance = albedo / pi * sum_l E_l V_l w_l (linear RGB, float32). E_l as planner/lights.py
// `irradiance`; V_l from the pass's shadow maps (2x2 PCF, slope-scaled bias); the dome light is
// pi L unoccluded (ambient factor 1). Defines: MAX_LIGHTS, MAX_VIEWS, PI.
// Alpha = 1 (coverage of the pixel centre).

in vec3 v_position;
flat in vec3 v_normal;
in vec3 v_color;
in vec2 v_uv;

uniform int lit;             // 0: albedo mode
uniform vec3 eye;            // world-space centre of projection (the lens point)

uniform int use_texture;
uniform sampler2D albedo_tex;  // row 0 = top of the image (uv v = 1), float RGB
uniform ivec2 wrap_mode;       // 0 repeat, 1 clamp, 2 mirror, 3 black (s, t)
uniform vec3 tex_scale;
uniform vec3 tex_bias;

uniform int n_lights;
uniform int light_kind[MAX_LIGHTS];      // 0 distant, 1 positional, 2 dome
uniform vec3 light_radiance[MAX_LIGHTS];
uniform vec3 light_pos[MAX_LIGHTS];      // positional: the sample point; distant: unit direction to the light
uniform vec3 light_normal[MAX_LIGHTS];   // emitting side (rect / disk); zero: isotropic
uniform float light_area[MAX_LIGHTS];    // scene units^2 (1 for distant)
uniform float light_weight[MAX_LIGHTS];  // the light sample's sampling weight
uniform int view_first[MAX_LIGHTS];      // shadow views of light l: [first, first + count)
uniform int view_count[MAX_LIGHTS];

uniform sampler2D shadow_atlas;          // linear depth (scene units) per texel, nearest
uniform mat4 shadow_view[MAX_VIEWS];     // view from world
uniform mat4 shadow_proj[MAX_VIEWS];     // clip from view
uniform vec4 shadow_tile[MAX_VIEWS];     // atlas texel origin (x, y), tile size, unused
uniform vec2 shadow_texel[MAX_VIEWS];    // world texel size = x * depth + y

out vec4 f_color;

int wrap_index(int i, int n, int mode, inout float ok) {
    if (mode == 1) return clamp(i, 0, n - 1);
    if (mode == 3) {
        if (i < 0 || i >= n) ok = 0.0;
        return clamp(i, 0, n - 1);
    }
    if (mode == 2) {
        int p = ((i % (2 * n)) + 2 * n) % (2 * n);
        return p < n ? p : 2 * n - 1 - p;
    }
    return ((i % n) + n) % n;
}

vec3 texture_albedo(vec2 uv) {  // planner/shading.py sample_texture: bilinear, v up
    ivec2 size = textureSize(albedo_tex, 0);
    float x = uv.x * float(size.x) - 0.5;
    float y = (1.0 - uv.y) * float(size.y) - 0.5;
    float x0 = floor(x), y0 = floor(y);
    float fx = x - x0, fy = y - y0;
    vec3 sum = vec3(0.0);
    for (int dy = 0; dy < 2; ++dy) {
        for (int dx = 0; dx < 2; ++dx) {
            float ok = 1.0;
            int xi = wrap_index(int(x0) + dx, size.x, wrap_mode.x, ok);
            int yi = wrap_index(int(y0) + dy, size.y, wrap_mode.y, ok);
            float w = (dx == 0 ? 1.0 - fx : fx) * (dy == 0 ? 1.0 - fy : fy);
            sum += w * ok * texelFetch(albedo_tex, ivec2(xi, yi), 0).rgb;
        }
    }
    return sum * tex_scale + tex_bias;
}

float shadow_lookup(int k, vec3 p, float tan_theta) {
    vec4 pv = shadow_view[k] * vec4(p, 1.0);
    vec4 clip = shadow_proj[k] * pv;
    if (clip.w <= 0.0) return -1.0;
    vec3 ndc = clip.xyz / clip.w;
    if (any(greaterThan(abs(ndc.xy), vec2(1.0)))) return -1.0;  // not in this view
    float depth = -pv.z;
    float texel = shadow_texel[k].x * depth + shadow_texel[k].y;
    float bias = texel * (1.5 + 2.0 * min(tan_theta, 10.0)) + 1e-5 * abs(depth);
    vec4 tile = shadow_tile[k];
    vec2 t = (0.5 * ndc.xy + 0.5) * tile.z - 0.5;  // texel coordinates in the tile
    vec2 t0 = floor(t);
    vec2 f = t - t0;
    float vis = 0.0;
    for (int dy = 0; dy < 2; ++dy) {
        for (int dx = 0; dx < 2; ++dx) {
            ivec2 q = clamp(ivec2(t0) + ivec2(dx, dy), ivec2(0), ivec2(int(tile.z) - 1));
            float stored = texelFetch(shadow_atlas, ivec2(tile.xy) + q, 0).r;
            float w = (dx == 0 ? 1.0 - f.x : f.x) * (dy == 0 ? 1.0 - f.y : f.y);
            vis += w * (depth - bias <= stored ? 1.0 : 0.0);
        }
    }
    return vis;
}

float visibility(int l, vec3 p, float tan_theta) {
    for (int k = view_first[l]; k < view_first[l] + view_count[l]; ++k) {
        float v = shadow_lookup(k, p, tan_theta);
        if (v >= 0.0) return v;
    }
    return 1.0;  // outside every view of the light: unoccluded
}

void main() {
    vec3 albedo = use_texture != 0 ? texture_albedo(v_uv) : v_color;
    if (lit == 0) {
        f_color = vec4(albedo, 1.0);
        return;
    }
    vec3 n = normalize(v_normal);
    vec3 view_dir = v_position - eye;
    vec3 facing = dot(n, view_dir) > 0.0 ? -n : n;
    vec3 e = vec3(0.0);
    for (int l = 0; l < n_lights; ++l) {
        vec3 radiance = light_radiance[l];
        if (light_kind[l] == 2) {  // dome: pi L, no occlusion
            e += PI * radiance * light_weight[l];
            continue;
        }
        vec3 to_light;
        float irr;
        if (light_kind[l] == 0) {
            to_light = light_pos[l];
            irr = max(dot(facing, to_light), 0.0);
        } else {
            vec3 delta = light_pos[l] - v_position;
            float dist2 = max(dot(delta, delta), 1e-30);
            to_light = delta * inversesqrt(dist2);
            float cos_s = max(dot(facing, to_light), 0.0);
            float cos_l = dot(light_normal[l], light_normal[l]) > 0.0 ? max(-dot(to_light, light_normal[l]), 0.0) : 1.0;
            irr = light_area[l] * cos_s * cos_l / dist2;
        }
        if (irr <= 0.0) continue;
        float c = clamp(dot(facing, to_light), 1e-4, 1.0);
        float v = visibility(l, v_position, sqrt(max(1.0 - c * c, 0.0)) / c);
        e += irr * radiance * v * light_weight[l];
    }
    f_color = vec4(albedo * e / PI, 1.0);
}
