// The streaming-shadows demo's scene, rendered at low resolution by the demo's own passes
// (examples/common/shadow_renderer.hpp: csm.comp's cascaded shadow maps, render.comp's three shadow modes from
// shaders/rtas/shadows.glsl) on the manager's TLAS, checked through render.comp's shadow masks:
//   - mode 2 (ray queries) matches a CPU ray cast of the same scene, pixel by pixel where the answer is clear;
//   - mode 0 (maps only) agrees with mode 2 on most sun-facing pixels of every cascade, but not on all of them: the
//     maps are real, with their bias and resolution;
//   - mode 1 (hybrid) is exactly what shadows.glsl defines: in the assisted cascades at grazing angles the map's
//     visibility unless the ray is occluded (then 0), and the map's visibility everywhere else.
// The shaders are ray-query GLSL: on a device without VK_KHR_ray_query every case says so by name and skips.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"

#include "common/shadow_renderer.hpp"
#include "common/shadow_scene.hpp"

#include <rtas/vulkan/manager.hpp>

#include "gpu_test_demo_shadows_shaders.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <vector>

using namespace rtas_test;

namespace {

// Small enough for a few seconds on lavapipe; the demo's own scene (300 meshes) and shadow-map size.
constexpr int width = 96, height = 54;
constexpr std::uint32_t mesh_count = 300, map_size = 512;

struct rendered_frame {
    example::scene_geometry geometry;
    std::vector<std::uint32_t> masks; // 3 x pixels: mode 0, 1, 2
    const std::uint32_t* mode(std::uint32_t m) const { return masks.data() + m * std::size_t{width * height}; }
};

template <class T>
T must(rtas::result<T> r) {
    REQUIRE_MESSAGE(r.has_value(), r.error().message);
    return std::move(*r);
}

// Builds every BLAS (no budget), then renders one frame in all three modes and keeps the masks.
rendered_frame render_frame() {
    gpu_context& g = gpu();
    example::demo_scene scene(g, mesh_count);
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 1;
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    rtas::vk::manager rt = must(rtas::vk::manager::create(g.d, info));
    example::shadow_renderer render(g, scene.geometry,
                                    {.width = width,
                                     .height = height,
                                     .map_size = map_size,
                                     .slots = 1,
                                     .max_casters = static_cast<std::uint32_t>(scene.records.size()),
                                     .surfaces = scene.records,
                                     .render_spirv = render_comp,
                                     .csm_spirv = csm_comp});
    seed::DrawContext dc;
    for (std::size_t m = 0; m < scene.meshes.size(); ++m) seed::draw_mesh(dc, *scene.meshes[m], scene.geometry.placement[m]);

    bool drawn = false;
    for (std::uint64_t f = 1; f <= 8 && !drawn; ++f) {
        VkCommandBuffer cmd = begin_commands();
        REQUIRE(rt.begin_frame(f, f - 1).has_value());
        const rtas::vk::pump_report built = rt.pump(cmd);
        REQUIRE(!built.first_error);
        const rtas::vk::tlas_report tlas = must(rt.build_tlas(cmd, dc));
        REQUIRE(!tlas.first_error);
        if (tlas.pack.skipped_not_ready == 0) {
            REQUIRE(tlas.pack.written == scene.meshes.size()); // one instance per mesh
            REQUIRE(rt.write_descriptor(render.tlas_set(0), 1).has_value());
            render.record(cmd, 0, dc, 0);
            drawn = true;
        }
        submit_and_wait(cmd);
    }
    REQUIRE(drawn);
    rendered_frame out{scene.geometry, std::vector<std::uint32_t>(render.masks(0), render.masks(0) + 3 * render.pixels())};
    rt.shutdown();
    render.destroy();
    scene.destroy(g);
    return out;
}

const rendered_frame& frame() {
    static const rendered_frame f = render_frame();
    return f;
}

// ---- the CPU ray cast: the scene's world-space triangles, per mesh behind its bounding box, per row behind theirs ----
struct cpu_mesh {
    std::vector<glm::vec3> p, n; // 3 per triangle: positions and vertex normals, world space
    glm::vec3 lo{std::numeric_limits<float>::max()}, hi{-std::numeric_limits<float>::max()};
    bool smooth = false; // render.comp shades props with their vertex normals, the ground with its face normal
};

// Consecutive meshes behind one box (props are placed row by row, so a group is about one row of the grid).
struct cpu_group {
    std::size_t first = 0, end = 0;
    glm::vec3 lo{std::numeric_limits<float>::max()}, hi{-std::numeric_limits<float>::max()};
};

// The slab test: the part of [t0, t1] where o + t d lies in the box [lo, hi] (grown by a margin), or t0 > t1.
bool clip_to_box(glm::vec3 o, glm::vec3 d, glm::vec3 lo, glm::vec3 hi, float& t0, float& t1) {
    for (int a = 0; a < 3 && t0 <= t1; ++a) {
        const float inv = 1.0f / d[a];
        float ta = (lo[a] - 1e-3f - o[a]) * inv, tb = (hi[a] + 1e-3f - o[a]) * inv;
        if (ta > tb) std::swap(ta, tb);
        t0 = std::max(t0, ta), t1 = std::min(t1, tb);
    }
    return t0 <= t1;
}

struct cpu_scene {
    std::vector<cpu_mesh> meshes;
    std::vector<cpu_group> groups;
    explicit cpu_scene(const example::scene_geometry& g) {
        for (std::size_t m = 0; m < g.meshes.size(); ++m) {
            cpu_mesh cm;
            cm.smooth = m != 0;
            const glm::mat4& x = g.placement[m];
            for (std::uint32_t i : g.meshes[m].indices) {
                const seed::Vertex& v = g.meshes[m].vertices[i];
                cm.p.push_back(glm::vec3(x * glm::vec4(v.position, 1.0f)));
                cm.n.push_back(glm::normalize(glm::mat3(x) * v.normal)); // rotation and uniform scale
                cm.lo = glm::min(cm.lo, cm.p.back()), cm.hi = glm::max(cm.hi, cm.p.back());
            }
            meshes.push_back(std::move(cm));
        }
        for (std::size_t m = 0; m < meshes.size(); m = groups.back().end) { // the ground alone, then grid rows
            cpu_group gr{m, m == 0 ? 1 : std::min(meshes.size(), m + g.grid_side)};
            for (std::size_t i = gr.first; i < gr.end; ++i) gr.lo = glm::min(gr.lo, meshes[i].lo), gr.hi = glm::max(gr.hi, meshes[i].hi);
            groups.push_back(gr);
        }
    }

    struct hit {
        float t;
        std::size_t mesh, tri;
    };
    // Closest hit in [tmin, tmax] along unit d, or the first one found when `any`.
    std::optional<hit> trace(glm::vec3 o, glm::vec3 d, float tmin, float tmax, bool any) const {
        std::optional<hit> best;
        for (const cpu_group& gr : groups) {
            float g0 = tmin, g1 = best ? best->t : tmax;
            if (!clip_to_box(o, d, gr.lo, gr.hi, g0, g1)) continue;
            for (std::size_t m = gr.first; m < gr.end; ++m) {
                const cpu_mesh& cm = meshes[m];
                float t0 = tmin, t1 = best ? best->t : tmax;
                if (!clip_to_box(o, d, cm.lo, cm.hi, t0, t1)) continue;
                for (std::size_t i = 0; i < cm.p.size(); i += 3) {
                    auto v = [](glm::vec3 q) { return rtas_test::vec3{q.x, q.y, q.z}; };
                    const float t = intersect_triangle(v(o), v(d), v(cm.p[i]), v(cm.p[i + 1]), v(cm.p[i + 2]));
                    if (t >= tmin && t <= tmax && (!best || t < best->t)) {
                        best = hit{t, m, i / 3};
                        if (any) return best;
                    }
                }
            }
        }
        return best;
    }

    // render.comp's shading normal at p on triangle `tri` of `mesh`, seen along d.
    glm::vec3 normal(const hit& h, glm::vec3 p, glm::vec3 d) const {
        const cpu_mesh& cm = meshes[h.mesh];
        const glm::vec3 a = cm.p[h.tri * 3], b = cm.p[h.tri * 3 + 1], c = cm.p[h.tri * 3 + 2];
        glm::vec3 n = glm::normalize(glm::cross(b - a, c - a));
        if (glm::dot(n, d) > 0.0f) n = -n;
        if (!cm.smooth) return n;
        const float area = glm::length(glm::cross(b - a, c - a));
        const float wb = glm::length(glm::cross(p - a, c - a)) / area, wc = glm::length(glm::cross(b - a, p - a)) / area;
        glm::vec3 sn = glm::normalize(cm.n[h.tri * 3] * (1.0f - wb - wc) + cm.n[h.tri * 3 + 1] * wb + cm.n[h.tri * 3 + 2] * wc);
        return glm::dot(sn, n) < 0.0f ? -sn : sn;
    }
};

float ulp(float x) {
    const float a = std::fabs(x);
    return std::nextafter(a, INFINITY) - a;
}

// What mode 2 must say for a primary ray through (x, y): shadows.glsl's rtas_occluded from the hit, with its bias.
struct cpu_pixel {
    bool surface = false, facing = false, shadowed = false;
    std::size_t mesh = 0;
    float ndotl = 0.0f;
    bool operator==(const cpu_pixel& o) const {
        return surface == o.surface && facing == o.facing && shadowed == o.shadowed && mesh == o.mesh;
    }
};

cpu_pixel cast(const cpu_scene& s, float x, float y) {
    const glm::vec3 d = example::camera_ray(x, y, width, height);
    cpu_pixel px;
    const auto h = s.trace(example::eye, d, 0.01f, 1.0e4f, false);
    if (!h) return px;
    const glm::vec3 p = example::eye + d * h->t;
    const glm::vec3 n = s.normal(*h, p, d), l = example::sun_direction;
    const float u = ulp(std::max({std::fabs(p.x), std::fabs(p.y), std::fabs(p.z)}));
    px.surface = true;
    px.mesh = h->mesh;
    px.ndotl = glm::dot(n, l);
    px.facing = px.ndotl > 0.0f;
    px.shadowed = s.trace(p + n * std::max(0.01f, 8.0f * u), l, std::max(0.02f, 16.0f * u), example::cascade_splits.w,
                          true).has_value();
    return px;
}

} // namespace

TEST_CASE("demo: mode 2's shadow mask matches a CPU ray cast of the scene") {
    if (!require_ray_query("test_demo_shadows: mode 2's shadow mask matches a CPU ray cast of the scene")) return;
    const rendered_frame& f = frame();
    const cpu_scene s(f.geometry);
    int decisive = 0, surfaces = 0, shadowed = 0, mismatches = 0;
    for (int y = 0; y < height; ++y)
        for (int x = 0; x < width; ++x) {
            // Clear answers only: the pixel's centre and four points a tenth of a pixel around it hit the same mesh
            // with the same facing and the same shadow, and the sun is not edge-on.
            const cpu_pixel c = cast(s, static_cast<float>(x), static_cast<float>(y));
            bool clear = !c.surface || std::fabs(c.ndotl) > 0.02f;
            for (float dy : {-0.1f, 0.1f})
                for (float dx : {-0.1f, 0.1f})
                    clear = clear && cast(s, static_cast<float>(x) + dx, static_cast<float>(y) + dy) == c;
            if (!clear) continue;
            ++decisive;
            const example::shadow_sample g = example::decode_mask(f.mode(2)[y * width + x]);
            const bool same = g.surface == c.surface && (!c.surface || (g.facing == c.facing && g.shadowed() == c.shadowed));
            if (!same) {
                ++mismatches;
                MESSAGE("pixel (" << x << ", " << y << "): GPU surface " << g.surface << " facing " << g.facing
                                  << " visibility " << g.visibility << ", CPU surface " << c.surface << " facing "
                                  << c.facing << " shadowed " << c.shadowed);
            }
            surfaces += c.surface ? 1 : 0;
            shadowed += c.surface && c.facing && c.shadowed ? 1 : 0;
            if (g.surface) CHECK((g.visibility == 0 || g.visibility == 255)); // ray queries: all or nothing
        }
    MESSAGE("mode 2 vs CPU ray cast: " << decisive << " of " << width * height << " pixels clear, " << surfaces
            << " surface, " << shadowed << " shadowed sun-facing, " << mismatches << " mismatches");
    CHECK(mismatches == 0);
    // Most pixels give a clear answer (79% measured at 96x54: a pixel spans up to half a world unit, so silhouettes
    // and shadow edges take the rest), and the scene has both lit and shadowed ones.
    CHECK(decisive > width * height * 7 / 10);
    CHECK(surfaces > decisive / 2);
    CHECK(shadowed > surfaces / 10);
}

TEST_CASE("demo: mode 0's shadow maps agree with the ray queries on most pixels of every cascade, not on all") {
    if (!require_ray_query("test_demo_shadows: mode 0's shadow maps agree with the ray queries on most pixels of every cascade, not on all"))
        return;
    const rendered_frame& f = frame();
    const example::mode_comparison c = example::compare_modes(f.masks.data(), std::size_t{width * height});
    std::size_t pixels = 0, disagree = 0, leaks = 0;
    for (std::uint32_t k = 0; k < example::cascade_count; ++k) {
        const auto& row = c.cascades[k];
        CAPTURE(k);
        CAPTURE(row.pixels);
        CAPTURE(row.map_vs_ray);
        REQUIRE(row.pixels > 100); // every cascade is on screen
        // Agreement measured on lavapipe: 97.3% (cascade 0) to 99.3% (cascade 3), 97.8% overall; the bounds leave
        // room for a different rasterizer's rounding, while a map that missed a cascade or a bias that swallowed
        // every contact shadow would break them.
        CHECK(row.map_vs_ray * 100 < row.pixels * 8); // > 92% agreement per cascade
        pixels += row.pixels, disagree += row.map_vs_ray, leaks += row.map_lit_ray_dark;
    }
    CHECK(disagree * 100 < pixels * 5); // > 95% overall
    // The maps are real: their bias lets light under casters (map lit, ray occluded) and their texels blur edges.
    CHECK(leaks > 0);
    CHECK(disagree > leaks);
    // The maps cast shadows of their own in every cascade (not "lit" everywhere): about as many shadowed pixels as
    // the ray queries find there.
    std::size_t map_shadowed[example::cascade_count] = {}, ray_shadowed[example::cascade_count] = {};
    for (std::size_t i = 0; i < std::size_t{width * height}; ++i) {
        const example::shadow_sample m0 = example::decode_mask(f.mode(0)[i]), m2 = example::decode_mask(f.mode(2)[i]);
        if (!m2.surface || !m2.facing) continue;
        map_shadowed[m2.cascade] += m0.shadowed() ? 1 : 0;
        ray_shadowed[m2.cascade] += m2.shadowed() ? 1 : 0;
    }
    for (std::uint32_t k = 0; k < example::cascade_count; ++k) {
        CAPTURE(k);
        MESSAGE("cascade " << k << ": " << c.cascades[k].pixels << " sun-facing pixels, " << ray_shadowed[k]
                << " shadowed by ray queries, " << map_shadowed[k] << " by the maps; they disagree on "
                << c.cascades[k].map_vs_ray << " (" << c.cascades[k].map_lit_ray_dark << " map lit, ray occluded)");
        CHECK(ray_shadowed[k] >= 5);
        CHECK(map_shadowed[k] * 2 > ray_shadowed[k]);
        CHECK(map_shadowed[k] < ray_shadowed[k] * 2);
    }
}

TEST_CASE("demo: mode 1 is the maps, with ray queries darkening the assisted cascades at grazing angles") {
    if (!require_ray_query("test_demo_shadows: mode 1 is the maps, with ray queries darkening the assisted cascades at grazing angles"))
        return;
    const rendered_frame& f = frame();
    int traced = 0, darkened = 0, kept = 0, surfaces = 0;
    for (std::size_t i = 0; i < std::size_t{width * height}; ++i) {
        const example::shadow_sample m0 = example::decode_mask(f.mode(0)[i]), m1 = example::decode_mask(f.mode(1)[i]),
                                     m2 = example::decode_mask(f.mode(2)[i]);
        // One primary ray per pixel, the same in every mode.
        REQUIRE(m0.surface == m2.surface);
        REQUIRE(m1.surface == m2.surface);
        if (!m2.surface) continue;
        ++surfaces;
        REQUIRE((m0.cascade == m2.cascade && m1.cascade == m2.cascade));
        REQUIRE((m0.grazing == m2.grazing && m1.grazing == m2.grazing && m1.facing == m2.facing));
        // The demo passes RTAS_DEFAULT_HYBRID_CASCADE_MASK (0b1110): every cascade but the first is assisted.
        REQUIRE(m1.assisted == (m1.cascade != 0));
        if (m1.assisted && m1.grazing) {
            ++traced;
            const std::uint32_t want = m2.visibility == 0 ? 0u : m0.visibility;
            CHECK_MESSAGE(m1.visibility == want, "pixel " << i);
            darkened += m1.visibility != m0.visibility ? 1 : 0;
        } else {
            CHECK_MESSAGE(m1.visibility == m0.visibility, "pixel " << i);
            ++kept;
        }
    }
    // Both branches are exercised, and the rays change what the maps said somewhere.
    CHECK(traced > surfaces / 5);
    CHECK(kept > surfaces / 5);
    CHECK(darkened > 0);
}
