// tlas_packer.hpp: record layout, typed packing over the three families through a real cache, coalescing,
// not-ready skipping, rejection, overflow, Morton order, allocation-free steady state, 1M instances; and
// packer_checks.hpp's per-object cases on the default path: the AVX2 plain pass where the compiler has the AVX2
// rows and the CPU runs them, else SSE2 (test_tlas_packer_sse2.cpp: the same on SSE2, test_tlas_packer_portable.cpp
// on the portable path).
#include <doctest/doctest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

#include "cpu/alloc_counter.hpp"
#include "cpu/packer_checks.hpp" // the per-object checks, here on the default path
#include "cpu/test_types.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/tlas_packer.hpp"

#if (defined(__x86_64__) || defined(_M_X64)) && !defined(RTAS_DETAIL_ROWS_SSE2)
#  error "x86-64 without the packer's SSE2 path: packer_checks.hpp would test the portable path twice"
#endif
#if (defined(__x86_64__) || defined(__i386__)) && (defined(__GNUC__) || defined(__clang__)) &&                      \
    !defined(RTAS_DETAIL_ROWS_AVX2)
#  error "GCC or Clang on x86 without the packer's AVX2 rows: packer_checks.hpp would test the SSE2 path twice"
#endif

#if defined(RTAS_DETAIL_ROWS_AVX2)
namespace {
// avx2_rows and default_rows on one transform: both records (fields 0x1234, address 0x5678), both finiteness
// answers, and whether avx2_rows::stream wrote avx2_rows::store's record. Compiled for AVX2; call only where
// avx2_rows_supported().
template <class T>
RTAS_DETAIL_TARGET_AVX2 void both_paths(const T& t, unsigned char (&avx2)[64], unsigned char (&sse2)[64], bool& avx2_finite,
                                        bool& sse2_finite, bool& stream_same) {
    const auto a = rtas::detail::avx2_rows::load(t);
    const auto s = rtas::detail::default_rows::load(t);
    avx2_finite = rtas::detail::avx2_rows::finite(a);
    sse2_finite = rtas::detail::default_rows::finite(s);
    rtas::detail::avx2_rows::store(avx2, a, 0x1234, 0x5678);
    rtas::detail::default_rows::store(sse2, s, 0x1234, 0x5678);
    // The non-temporal store writes the same 64 bytes.
    alignas(64) unsigned char streamed[64];
    rtas::detail::avx2_rows::stream(streamed, a, 0x1234, 0x5678);
    rtas::detail::avx2_rows::stream_fence();
    stream_same = std::memcmp(streamed, avx2, sizeof streamed) == 0;
}
template <class T>
void check_avx2_against_sse2() {
    std::uint64_t st = 7;
    auto next = [&] { st = st * 6364136223846793005ull + 1442695040888963407ull; return std::uint32_t(st >> 32); };
    std::size_t record_mismatches = 0, finite_mismatches = 0, stream_mismatches = 0, accepted = 0;
    for (int i = 0; i < 20000; ++i) {
        std::uint32_t bits[16];
        for (auto& b : bits) {
            b = next();
            // Mostly finite, now and then an all-ones exponent in one position (NaN or infinity).
            if ((b & 0x7f800000u) == 0x7f800000u && (next() & 3)) b &= ~0x40000000u;
        }
        T t{};
        static_assert(sizeof(T) <= sizeof bits);
        std::memcpy(&t, bits, sizeof(T));
        unsigned char a[64], s[64];
        bool af = false, sf = false, same_stream = false;
        both_paths(t, a, s, af, sf, same_stream);
        finite_mismatches += af != sf;
        stream_mismatches += !same_stream;
        if (sf) {
            ++accepted;
            record_mismatches += std::memcmp(a, s, sizeof a) != 0;
        }
    }
    CHECK(finite_mismatches == 0);
    CHECK(record_mismatches == 0);
    CHECK(stream_mismatches == 0);
    CHECK(accepted > 1000);
    CHECK(accepted < 20000);
}
} // namespace

TEST_CASE_TEMPLATE("AVX2 rows equal the SSE2 rows bit for bit: records (stored and streamed) and finiteness over "
                   "random bit patterns", T,
                   rtas::transform3x4, VkTransformMatrixKHR, float[3][4], float[12], std::array<float, 12>, glm::mat4) {
    CHECK(rtas::detail::avx2_rows_supported() == (__builtin_cpu_supports("avx2") != 0));
    if (!rtas::detail::avx2_rows_supported()) {
        MESSAGE("this CPU has no AVX2: the packer runs its SSE2 pass here");
        return;
    }
    check_avx2_against_sse2<T>();
}
#endif

namespace {
struct payload { int id = 0; };
struct no_retire { void operator()(payload&&) const {} };
// Clears itself: the cache asserts that no payload is left at destruction.
struct cache : rtas::basic_blas_cache<payload> {
    ~cache() { clear(no_retire{}); }
};

// The backend's lookup: request (queues on miss) and answer ready + address.
struct cache_lookup {
    cache* c;
    std::uint64_t frame;
    std::size_t queued = 0;
    template <class M>
    rtas::blas_ref operator()(const M& mesh) {
        auto r = c->request(mesh, frame, no_retire{});
        if (!r) return {};
        queued += r->queued_now;
        return *r;
    }
};
void build_all(cache& c) {
    std::vector<rtas::blas_handle> hs;
    c.for_each([&](rtas::blas_handle h, const cache::entry_type& e) { if (e.state == rtas::blas_state::queued) hs.push_back(h); });
    for (auto h : hs) {
        REQUIRE(c.mark_building(h));
        REQUIRE(c.mark_built(h, payload{int(h.index)}, 0x10000ull * (h.index + 1), 10));
    }
}
} // namespace

TEST_CASE("instance_record is bit-for-bit VkAccelerationStructureInstanceKHR") {
    rtas::instance_record r{};
    r.transform = test::translation(1, 2, 3);
    r.custom_index = 0xABCDEF;
    r.mask = 0x5A;
    r.sbt_offset = 0x123456;
    r.flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FLIP_FACING_BIT_KHR;
    r.blas_address = 0x1122334455667788ull;
    VkAccelerationStructureInstanceKHR v{};
    std::memcpy(&v, &r, sizeof r);
    CHECK(std::uint32_t(v.instanceCustomIndex) == 0xABCDEF);
    CHECK(std::uint32_t(v.mask) == 0x5A);
    CHECK(std::uint32_t(v.instanceShaderBindingTableRecordOffset) == 0x123456);
    CHECK(std::uint32_t(v.flags) == VK_GEOMETRY_INSTANCE_TRIANGLE_FLIP_FACING_BIT_KHR);
    CHECK(v.accelerationStructureReference == 0x1122334455667788ull);
    CHECK(v.transform.matrix[1][3] == 2.0f);
}

TEST_CASE_TEMPLATE("pack: not-ready meshes are skipped and queued, then packed once ready", F, RTAS_TEST_FAMILIES) {
    cache c;
    typename F::context dc;
    auto a = F::make_mesh(1, 3, 2), b = F::make_mesh(2, 1, 2);
    F::place(dc, a, test::translation(0, 0, 0), 1);
    F::place(dc, b, test::translation(5, 0, 0), 2);
    F::place(dc, a, test::translation(9, 0, 0), 3);
    rtas::tlas_packer p({.coalesce = false});
    std::vector<rtas::instance_record> out(16);
    cache_lookup look{&c, 1};
    auto s = p.pack(dc, out, look);
    REQUIRE(s);
    CHECK(s->written == 0);
    CHECK(s->skipped_not_ready == test::object_count(dc));
    CHECK(look.queued == 2);
    CHECK(c.size() == 2);
    build_all(c);
    look.frame = 2;
    s = p.pack(dc, out, look);
    REQUIRE(s);
    CHECK(s->written == test::object_count(dc)); // no coalescing: one per render object
    CHECK(s->skipped_not_ready == 0);
    for (std::size_t i = 0; i < s->written; ++i) {
        CHECK(std::uint32_t(out[i].mask) == 0xFF);
        CHECK(std::uint32_t(out[i].flags) == VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR);
        CHECK(out[i].blas_address != 0);
    }
    // Every mesh was touched at frame 2 (pinned while that frame is in flight).
    c.for_each([](rtas::blas_handle, const cache::entry_type& e) { CHECK(e.last_used == 2); });
}

TEST_CASE_TEMPLATE("coalescing: one record per mesh placement, adjacent or not (seed defect 8)", F, RTAS_TEST_FAMILIES) {
    cache c;
    typename F::context dc;
    auto a = F::make_mesh(1, 4, 2), b = F::make_mesh(2, 2, 2);
    F::place(dc, a, test::translation(0, 0, 0));
    F::place(dc, b, test::translation(1, 0, 0));
    F::place(dc, a, test::translation(0, 0, 0)); // same placement again, not adjacent
    F::place(dc, a, test::translation(2, 0, 0)); // other placement
    cache_lookup look{&c, 1};
    rtas::tlas_packer p;
    std::vector<rtas::instance_record> out(32);
    (void)p.pack(dc, out, look);
    build_all(c);
    auto s = p.pack(dc, out, look);
    REQUIRE(s);
    CHECK(s->written == 3); // a@0, b@1, a@2
    CHECK(s->coalesced == test::object_count(dc) - 3);
    CHECK(out[0].transform.m[0][3] == 0.0f);
    CHECK(out[1].transform.m[0][3] == 1.0f);
    CHECK(out[2].transform.m[0][3] == 2.0f);
    CHECK(out[0].blas_address == out[2].blas_address);
    CHECK(out[0].blas_address != out[1].blas_address);
}

TEST_CASE("coalescing keeps records that differ in any field") {
    flat::mesh m{.id = 1, .surfaces = {test::make_surface(0, 0, 1)}, .buffers = {}};
    flat::scene sc;
    flat::object o{.mesh = &m, .transform = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0}};
    sc.objects = {o, o, o, o, o, o};
    sc.objects[1].mask = 1;
    sc.objects[2].custom_index = 7;
    sc.objects[3].sbt_offset = 2;
    sc.objects[4].transform[11] = 0.5f;
    rtas::tlas_packer p;
    std::vector<rtas::instance_record> out(8);
    auto s = p.pack(sc, out, [](const flat::mesh*) { return rtas::blas_ref{true, 0x100}; });
    REQUIRE(s);
    CHECK(s->written == 5);
    CHECK(s->coalesced == 1);
}

TEST_CASE("rejection: non-finite transforms and out-of-range fields are skipped, counted, first message kept") {
    flat::mesh m{.id = 1, .surfaces = {test::make_surface(0, 0, 1)}, .buffers = {}};
    flat::scene sc;
    flat::object o{.mesh = &m, .transform = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0}};
    sc.objects = {o, o, o, o, o};
    sc.objects[0].transform[3] = std::numeric_limits<float>::quiet_NaN();
    sc.objects[1].custom_index = 1u << 24;
    sc.objects[2].sbt_offset = 1u << 24;
    sc.objects[3].mask = 0x100;
    sc.objects[4].custom_index = (1u << 24) - 1; // the largest legal value
    rtas::tlas_packer p;
    std::vector<rtas::instance_record> out(8);
    std::size_t lookups = 0;
    auto s = p.pack(sc, out, [&](const flat::mesh*) { ++lookups; return rtas::blas_ref{true, 0x100}; });
    REQUIRE(s);
    CHECK(s->rejected == 4);
    CHECK(s->written == 1);
    CHECK(lookups == 1); // rejected objects are not looked up (not queued)
    CHECK(std::uint32_t(out[0].custom_index) == (1u << 24) - 1);
    CHECK(p.first_rejection().code == rtas::errc::non_finite_transform);
    CHECK(p.first_rejection().message.find("render object 0") != std::string::npos);
    sc.objects[0].transform[3] = std::numeric_limits<float>::infinity();
    s = p.pack(sc, out, [](const flat::mesh*) { return rtas::blas_ref{true, 0x100}; });
    CHECK(s->rejected == 4);
    sc.objects.erase(sc.objects.begin());
    s = p.pack(sc, out, [](const flat::mesh*) { return rtas::blas_ref{true, 0x100}; });
    CHECK(p.first_rejection().code == rtas::errc::out_of_range);
    // ready with address 0 is rejected, not written.
    sc.objects = {o};
    s = p.pack(sc, out, [](const flat::mesh*) { return rtas::blas_ref{true, 0}; });
    CHECK(s->written == 0);
    CHECK(p.first_rejection().code == rtas::errc::invalid_argument);
}

TEST_CASE("overflow: capacity_exceeded, exact required count, nothing written past the span") {
    std::vector<flat::mesh> ms(10);
    flat::scene sc;
    for (std::uint64_t i = 0; i < 10; ++i) {
        ms[i] = flat::mesh{.id = i + 1, .surfaces = {test::make_surface(i, 0, 1)}, .buffers = {}};
        flat::object o{.mesh = &ms[i], .transform = {1, 0, 0, float(i), 0, 1, 0, 0, 0, 0, 1, 0}};
        sc.objects.push_back(o);
        sc.objects.push_back(o); // duplicate: coalesced, not counted twice
    }
    auto look = [](const flat::mesh* m) { return rtas::blas_ref{true, m->id << 8}; };
    for (bool coalesce : {true, false}) {
        for (bool order : {false, true}) {
            rtas::tlas_packer p({.coalesce = coalesce, .spatial_order = order});
            std::vector<rtas::instance_record> buf(8);
            std::memset(buf.data(), 0xCD, buf.size() * sizeof(rtas::instance_record));
            auto s = p.pack(sc, std::span(buf).first(6), look);
            REQUIRE_FALSE(s);
            CHECK(s.code() == rtas::errc::capacity_exceeded);
            CHECK(p.stats().written == 6);
            CHECK(p.stats().required == (coalesce ? 10u : 20u));
            CHECK(p.stats().overflow == p.stats().required - 6);
            const unsigned char* guard = reinterpret_cast<const unsigned char*>(&buf[6]);
            for (std::size_t k = 0; k < 2 * sizeof(rtas::instance_record); ++k) CHECK(guard[k] == 0xCD);
        }
    }
}

TEST_CASE("spatial order: records follow the Morton curve and keep their custom index") {
    std::vector<flat::mesh> ms(1);
    ms[0] = flat::mesh{.id = 1, .surfaces = {test::make_surface(0, 0, 1)}, .buffers = {}};
    flat::scene sc;
    std::uint64_t st = 7;
    auto rnd = [&] { st = st * 6364136223846793005ull + 1442695040888963407ull; return float((st >> 40) % 1000); };
    for (std::uint32_t i = 0; i < 2000; ++i) {
        flat::object o{.mesh = &ms[0], .transform = {1, 0, 0, rnd(), 0, 1, 0, rnd(), 0, 0, 1, rnd()}, .custom_index = i};
        sc.objects.push_back(o);
    }
    rtas::tlas_packer p({.coalesce = true, .spatial_order = true});
    std::vector<rtas::instance_record> out(sc.objects.size());
    auto s = p.pack(sc, out, [](const flat::mesh*) { return rtas::blas_ref{true, 0x100}; });
    REQUIRE(s);
    // Recompute the codes from the written records: non-decreasing; each record's custom index still names the
    // object whose translation it carries.
    float lo[3] = {1e30f, 1e30f, 1e30f}, hi[3] = {-1e30f, -1e30f, -1e30f};
    for (std::size_t i = 0; i < s->written; ++i)
        for (int a = 0; a < 3; ++a) {
            lo[a] = std::min(lo[a], out[i].transform.m[a][3]);
            hi[a] = std::max(hi[a], out[i].transform.m[a][3]);
        }
    std::uint64_t prev = 0;
    std::size_t unsorted_input = 0;
    for (std::size_t i = 0; i < s->written; ++i) {
        std::uint32_t q[3];
        for (int a = 0; a < 3; ++a)
            q[a] = std::uint32_t((double(out[i].transform.m[a][3]) - lo[a]) * (double((1u << 21) - 1) / (double(hi[a]) - lo[a])));
        const std::uint64_t code = rtas::detail::morton3(q[0], q[1], q[2]);
        CHECK(code >= prev);
        prev = code;
        const auto& src = sc.objects[std::uint32_t(out[i].custom_index)];
        CHECK(src.transform[3] == out[i].transform.m[0][3]);
        CHECK(src.transform[7] == out[i].transform.m[1][3]);
        unsorted_input += out[i].custom_index != i;
    }
    CHECK(unsorted_input > 0); // the order did change
    CHECK(rtas::detail::morton3(1, 0, 0) == 1);
    CHECK(rtas::detail::morton3(0, 1, 0) == 2);
    CHECK(rtas::detail::morton3(0, 0, 1) == 4);
    CHECK(rtas::detail::morton3(0x1FFFFF, 0x1FFFFF, 0x1FFFFF) == 0x7FFFFFFFFFFFFFFFull);
}

TEST_CASE("steady state is allocation-free (coalescing and Morton order on)") {
    std::vector<flat::mesh> ms(50);
    flat::scene sc;
    for (std::uint64_t i = 0; i < 50; ++i) {
        ms[i] = flat::mesh{.id = i + 1, .surfaces = {test::make_surface(i, 0, 1)}, .buffers = {}};
        for (int k = 0; k < 4; ++k)
            sc.objects.push_back({.mesh = &ms[i], .transform = {1, 0, 0, float(i), 0, 1, 0, float(k % 2), 0, 0, 1, 0}});
    }
    rtas::tlas_packer p({.coalesce = true, .spatial_order = true});
    std::vector<rtas::instance_record> out(sc.objects.size());
    auto look = [](const flat::mesh* m) { return rtas::blas_ref{true, m->id << 8}; };
    REQUIRE(p.pack(sc, out, look));
    const std::size_t before = test::allocations;
    for (int f = 0; f < 20; ++f) REQUIRE(p.pack(sc, out, look)->written == 100);
    CHECK(test::allocations == before);
}

TEST_CASE("1M render objects pack in one pass") {
    constexpr std::size_t n = 1'000'000;
    std::vector<flat::mesh> ms(1000);
    for (std::uint64_t i = 0; i < ms.size(); ++i) ms[i] = flat::mesh{.id = i + 1, .surfaces = {test::make_surface(i, 0, 1)}, .buffers = {}};
    flat::scene sc;
    sc.objects.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
        sc.objects[i].mesh = &ms[i % ms.size()];
        sc.objects[i].transform = {1, 0, 0, float(i % 1024), 0, 1, 0, float(i / 1024), 0, 0, 1, float(i % 7)};
    }
    rtas::tlas_packer p({.coalesce = true, .spatial_order = true, .initial_capacity = n});
    std::vector<rtas::instance_record> out(n);
    const auto t0 = std::chrono::steady_clock::now();
    auto s = p.pack(sc, out, [](const flat::mesh* m) { return rtas::blas_ref{true, m->id << 8}; });
    const double ms_taken = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    REQUIRE(s);
    CHECK(s->written == n);
    const auto t1 = std::chrono::steady_clock::now();
    s = p.pack(sc, out, [](const flat::mesh* m) { return rtas::blas_ref{true, m->id << 8}; });
    const double again = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t1).count();
    REQUIRE(s);
    CHECK(s->written == n);
    MESSAGE("packed 1M instances (coalesce + Morton): first " << ms_taken << " ms, steady " << again << " ms");
}

// Reference for the coalescing and ordering contract: first occurrences in input order, then (Morton) a stable
// sort of those by code. Checked against every mode on inputs with non-adjacent duplicates, many records per
// Morton cell (short runs compared pairwise, long runs hashed) and a table that grows within one pack.
TEST_CASE("coalescing and Morton order match a naive reference (non-adjacent duplicates, shared cells, growth)") {
    std::vector<flat::mesh> ms(40);
    for (std::uint64_t i = 0; i < ms.size(); ++i) ms[i] = flat::mesh{.id = i + 1, .surfaces = {test::make_surface(i, 0, 1)}, .buffers = {}};
    auto look = [](const flat::mesh* m) { return rtas::blas_ref{true, m->id << 8}; };
    auto make_scene = [&](std::size_t placements, std::uint64_t seed) {
        flat::scene sc;
        std::uint64_t st = seed;
        auto rnd = [&](std::uint64_t mod) { st = st * 6364136223846793005ull + 1442695040888963407ull; return (st >> 33) % mod; };
        for (std::size_t i = 0; i < placements; ++i) {
            flat::object o{.mesh = &ms[rnd(ms.size())], .transform = {1, 0, 0, float(rnd(8)), 0, 1, 0, float(rnd(4)), 0, 0, 1, 0}};
            o.mask = 0xF0u | std::uint32_t(rnd(2));
            const std::size_t copies = 1 + rnd(3); // adjacent duplicates (the seed's surfaces)
            for (std::size_t k = 0; k < copies; ++k) sc.objects.push_back(o);
        }
        // Everything at one spot with many meshes: one long run of equal Morton codes.
        for (std::size_t i = 0; i < 100; ++i)
            sc.objects.push_back({.mesh = &ms[i % ms.size()], .transform = {1, 0, 0, 3, 0, 1, 0, 2, 0, 0, 1, 0}});
        return sc;
    };
    auto reference = [](const flat::scene& sc, bool coalesce, bool order) {
        std::vector<rtas::instance_record> u;
        for (const auto& o : sc.objects) {
            rtas::instance_record r{};
            for (int i = 0; i < 12; ++i) r.transform.m[i / 4][i % 4] = o.transform[std::size_t(i)];
            r.custom_index = o.custom_index & 0xFFFFFFu;
            r.mask = o.mask & 0xFFu;
            r.sbt_offset = o.sbt_offset & 0xFFFFFFu;
            r.flags = rtas::default_instance_flags;
            r.blas_address = o.mesh->id << 8;
            bool dup = false;
            if (coalesce)
                for (const auto& e : u) dup = dup || std::memcmp(&e, &r, sizeof r) == 0;
            if (!dup) u.push_back(r);
        }
        if (order && u.size() > 1) {
            float lo[3], hi[3];
            for (int a = 0; a < 3; ++a) lo[a] = hi[a] = u[0].transform.m[a][3];
            for (const auto& r : u)
                for (int a = 0; a < 3; ++a) lo[a] = std::min(lo[a], r.transform.m[a][3]), hi[a] = std::max(hi[a], r.transform.m[a][3]);
            auto code = [&](const rtas::instance_record& r) {
                std::uint32_t q[3];
                for (int a = 0; a < 3; ++a) {
                    const double ext = double(hi[a]) - double(lo[a]);
                    const double scale = ext > 0 ? double((1u << 21) - 1) / ext : 0.0;
                    q[a] = std::uint32_t((double(r.transform.m[a][3]) - double(lo[a])) * scale);
                }
                return rtas::detail::morton3(q[0], q[1], q[2]);
            };
            std::stable_sort(u.begin(), u.end(), [&](const auto& a, const auto& b) { return code(a) < code(b); });
        }
        return u;
    };
    for (bool coalesce : {false, true})
        for (bool order : {false, true}) {
            CAPTURE(coalesce);
            CAPTURE(order);
            rtas::tlas_packer p({.coalesce = coalesce, .spatial_order = order});
            // Small frame first, then a larger one: the coalescing table and the staging grow mid-pack.
            for (std::size_t placements : {10u, 700u, 700u}) {
                const flat::scene sc = make_scene(placements, 11);
                const auto ref = reference(sc, coalesce, order);
                std::vector<rtas::instance_record> out(sc.objects.size());
                auto s = p.pack(sc, out, look);
                REQUIRE(s);
                REQUIRE(s->written == ref.size());
                CHECK(s->coalesced == sc.objects.size() - ref.size());
                CHECK(std::memcmp(out.data(), ref.data(), ref.size() * sizeof(rtas::instance_record)) == 0);
                // Too small a span: the first records of the same sequence, nothing past the end.
                std::vector<rtas::instance_record> small(ref.size() / 2 + 1);
                std::memset(small.data(), 0xCD, small.size() * sizeof(rtas::instance_record));
                auto o = p.pack(sc, std::span(small).first(small.size() - 1), look);
                REQUIRE_FALSE(o);
                CHECK(p.stats().required == ref.size());
                CHECK(std::memcmp(small.data(), ref.data(), (small.size() - 1) * sizeof(rtas::instance_record)) == 0);
                const auto* guard = reinterpret_cast<const unsigned char*>(&small.back());
                for (std::size_t k = 0; k < sizeof(rtas::instance_record); ++k) CHECK(guard[k] == 0xCD);
            }
        }
}

TEST_CASE("order_key: same BLAS in the same slots keeps it; a reorder or a swapped BLAS changes it, in every mode") {
    std::vector<flat::mesh> ms(1);
    ms[0] = flat::mesh{.id = 1, .surfaces = {test::make_surface(0, 0, 1)}, .buffers = {}};
    auto scene_at = [&](float x0, float x1, float x2) {
        flat::scene sc;
        const float xs[3] = {x0, x1, x2};
        for (std::uint32_t i = 0; i < 3; ++i)
            sc.objects.push_back(flat::object{.mesh = &ms[0], .transform = {1, 0, 0, xs[i], 0, 1, 0, 0, 0, 0, 1, 0},
                                              .custom_index = i});
        return sc;
    };
    std::uint64_t address = 0x100;
    auto key_of = [&](rtas::tlas_packer& p, const flat::scene& sc) {
        std::vector<rtas::instance_record> out(sc.objects.size());
        auto s = p.pack(sc, out, [&](const flat::mesh*) { return rtas::blas_ref{true, address}; });
        REQUIRE(s);
        REQUIRE(s->written == 3);
        return s->order_key;
    };
    for (bool coalesce : {false, true}) {
        for (bool order : {false, true}) {
            CAPTURE(coalesce);
            CAPTURE(order);
            rtas::tlas_packer p({.coalesce = coalesce, .spatial_order = order});
            address = 0x100;
            const auto base = key_of(p, scene_at(0, 10, 20));
            CHECK(key_of(p, scene_at(0, 10, 20)) == base);   // deterministic
            CHECK(key_of(p, scene_at(0.5f, 10, 20)) == base); // moved, same slots: an update keeps its quality
            address = 0x200;
            CHECK(key_of(p, scene_at(0, 10, 20)) != base);   // another BLAS: rebuild
            address = 0x100;
            if (order) CHECK(key_of(p, scene_at(30, 10, 20)) != base); // object 0 moved past the others: reordered
        }
    }
}
