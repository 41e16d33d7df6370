// hello: the smallest complete use of rtas. Two meshes described by plain members (a `surfaces` range of
// rtas::surface_desc and an `id`; no traits to write), a draw list with `objects`, two frames in flight. Each frame:
// begin_frame, pump (builds under a budget of ONE mesh per frame, like the seed), build_tlas from the draw list,
// bind the TLAS and trace a 4x4 grid of rays. Meshes whose BLAS is not built yet are simply absent from that
// frame's TLAS, so the hit pattern fills in over the first frames. Exits non-zero if the final pattern is wrong
// or validation said anything.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <vector>

#include "common/example_context.hpp"
#include "common/hello_trace.hpp"
#include "common/hello_scene.hpp" // Mesh, Object, DrawList: the application's own types

#include <rtas/vulkan/manager.hpp>

#include "rtas_hello_shaders.hpp"

namespace {

using example::DrawList;
using example::Mesh;
using example::Object;

constexpr std::uint64_t frames = 6;
const auto& expected = example::hello_expected;

} // namespace

int main(int argc, char** argv) {
    example::context ctx(argc, argv);

    // Geometry (examples/common/hello_scene.hpp): a ground square and a tile, drawn three times in all.
    example::hello_scene scene(ctx);
    const DrawList& draw = scene.draw;

    // The manager: two frames in flight, the seed's budget of one BLAS build per frame.
    rtas::vk::manager_create_info info;
    info.frames_in_flight = ctx.frames_in_flight;
    info.budget = {.max_builds = 1};
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    auto created = rtas::vk::manager::create(ctx.d, info);
    if (!created) example::fail(created.error().message);
    rtas::vk::manager rt = std::move(*created);

    example::hello_trace trace(ctx, hello_comp); // the 4x4 grid, one hit buffer per frame in flight

    // A frame's hits are read once its fence has been waited on (two frames later, or at the end).
    int wrong = 0;
    auto report = [&](std::uint64_t frame) {
        const auto* h = trace.hits(frame);
        std::printf("frame %llu saw:", static_cast<unsigned long long>(frame));
        for (int row = 0; row < 4; ++row) {
            char line[5] = {};
            for (int col = 0; col < 4; ++col) {
                const float t = h[(row * 4 + col) * 2], ci = h[(row * 4 + col) * 2 + 1];
                line[col] = t < 0 ? '.' : static_cast<char>(ci);
                const float want_t = example::hello_expected_t(expected[row][col]);
                if (frame == frames && (line[col] != expected[row][col] || std::fabs(t - want_t) > 1e-4f)) ++wrong;
                if (frame == 1 && t >= 0) ++wrong; // nothing is built before the first pump
            }
            std::printf(" %s", line);
        }
        std::printf("\n");
    };

    for (std::uint64_t f = 1; f <= frames; ++f) {
        VkCommandBuffer cmd = ctx.begin_frame(f); // waits for frame f - 2
        if (f > ctx.frames_in_flight) report(f - ctx.frames_in_flight);
        if (auto begun = rt.begin_frame(f, ctx.completed_before(f)); !begun) example::fail(begun.error().message);
        const auto built = rt.pump(cmd);
        auto tlas = rt.build_tlas(cmd, draw);
        if (!tlas) example::fail(tlas.error().message);
        std::printf("frame %llu: built %u BLAS, %zu instances (%zu render objects, %zu not ready), TLAS %s\n",
                    static_cast<unsigned long long>(f), built.built, tlas->pack.written, tlas->pack.visited,
                    tlas->pack.skipped_not_ready, tlas->updated ? "update" : "build");
        trace.record(cmd, rt, f);
        ctx.compute_to_host_barrier(cmd);
        ctx.end_frame(f);
    }
    ctx.wait_idle();
    for (std::uint64_t f = frames - ctx.frames_in_flight + 1; f <= frames; ++f) report(f);

    rt.shutdown();
    trace.destroy();
    scene.destroy(ctx);
    if (wrong) std::fprintf(stderr, "hello: %d ray(s) saw the wrong thing\n", wrong);
    else std::printf("hello: the final frame's hits match (g ground, A/B tiles, . miss)\n");
    const int rc = ctx.finish();
    return wrong ? 1 : rc;
}
