// Shared by the runtime's compute passes (gpu/runtime.py). Defines injected by gpu/shaders.py:
// KAPPA_D (candidate-key distance weight, double), LOCAL (work-group size).
// Layouts are flat std430 arrays indexed like the CPU executor's (layer * N + row * W + column).

#extension GL_ARB_gpu_shader_fp64 : require

const float INF_F = uintBitsToFloat(0x7f800000u);
const double INF_D = double(uintBitsToFloat(0x7f800000u));

// (accepted, key) of a candidate q = (qx, qy, qz, m) for the output pixel centre c (gpu/executor.py)
bool evaluate_candidate(vec4 q, dvec2 c, out double key) {
    precise double dx = abs(c.x - double(q.x));
    precise double dy = abs(c.y - double(q.y));
    key = INF_D;
    if (!(max(dx, dy) < double(q.w))) {
        return false;
    }
    precise double qz = double(q.z);
    precise double k = qz + KAPPA_D * abs(qz) * sqrt(dx * dx + dy * dy);
    key = k;
    return true;
}
