// The hit record the test tracers write, shared by the ray-query tracer (trace.comp) and the ray-tracing-pipeline
// tracer (trace.rgen/.rmiss/.rchit/.rahit). Same layout as rtas_test::hit (32 bytes).
struct Hit {
    float t;
    int custom_index;
    int instance_id;
    int primitive_id;
    int geometry_index;
    uint committed;
    uint candidates;
    uint front_face;
};
