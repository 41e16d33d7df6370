// bench_gpu's incoherent rays, shared by trace.comp (ray query) and trace.rgen (ray-tracing pipeline): ray i gets a
// hashed origin inside the scene box [0, extent]^3 and a hashed direction on the unit sphere.
layout(push_constant) uniform Push {
    uint count;    // rays
    uint seed;
    float extent;  // scene box is [0, extent]^3
    float tmax;
} p;

uint pcg(uint v) {
    uint state = v * 747796405u + 2891336453u;
    uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}
float unorm(inout uint s) { s = pcg(s); return float(s) * (1.0 / 4294967296.0); }

void bench_ray(uint i, out vec3 o, out vec3 d) {
    uint s = pcg(i ^ p.seed);
    o = vec3(unorm(s), unorm(s), unorm(s)) * p.extent;
    float z = unorm(s) * 2.0 - 1.0;
    float phi = unorm(s) * 6.2831853;
    float r = sqrt(max(0.0, 1.0 - z * z));
    d = vec3(r * cos(phi), r * sin(phi), z);
}
