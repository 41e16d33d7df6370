#ifndef RTAS_TESTS_CPU_PACKER_CHECKS_HPP
#define RTAS_TESTS_CPU_PACKER_CHECKS_HPP

// The TLAS packer's per-object path, checked value by value against the scalar rules (detail::finite,
// to_transform, the field widths) for every transform type rtas loads itself, in every mode. Included by two test
// executables: test_tlas_packer.cpp (the SSE2 row path on x86-64) and test_tlas_packer_portable.cpp
// (RTAS_DETAIL_NO_SSE2: the portable path), so both paths answer the same cases.

#include <doctest/doctest.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cstdint>
#include <cstring>
#include <limits>
#include <list>
#include <memory>
#include <ranges>
#include <span>
#include <type_traits>
#include <string>
#include <utility>
#include <vector>

#include <glm/glm.hpp>

#include "cpu/test_types.hpp"
#include "rtas/glm.hpp"
#include "rtas/tlas_packer.hpp"

namespace packer_checks {

// A draw context whose objects hold a transform of type T (detected members) and all four optional fields.
template <class T>
struct object {
    const flat::mesh* mesh = nullptr;
    T transform{};
    std::uint64_t mask = 0xFF, flags = 0, custom_index = 0, sbt_offset = 0;
};
template <class T, template <class...> class Container = std::vector>
struct scene {
    Container<object<T>> objects;
};

// Element (row, col) of the row-major 3x4 that T stands for.
inline float& at(rtas::transform3x4& t, int r, int c) { return t.m[r][c]; }
inline float& at(VkTransformMatrixKHR& t, int r, int c) { return t.matrix[r][c]; }
inline float& at(float (&t)[3][4], int r, int c) { return t[r][c]; }
inline float& at(float (&t)[12], int r, int c) { return t[r * 4 + c]; }
inline float& at(std::array<float, 12>& t, int r, int c) { return t[std::size_t(r * 4 + c)]; }
inline float& at(glm::mat4& t, int r, int c) { return t[c][r]; } // column-major

template <class T>
void set_identity_at(T& t, float x) {
    if constexpr (std::is_same_v<T, glm::mat4>) t = glm::mat4(1.0f);
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 4; ++c) at(t, r, c) = r == c ? 1.0f : 0.0f;
    at(t, 0, 3) = x;
}

inline float from_bits(std::uint32_t b) { return std::bit_cast<float>(b); }

// What the packer must write for o: to_transform's bits, the fields, the address.
template <class T>
rtas::instance_record reference(const object<T>& o, std::uint64_t address) {
    rtas::instance_record r{};
    r.transform = rtas::to_transform(o.transform);
    r.custom_index = std::uint32_t(o.custom_index) & 0xFFFFFFu; // only called for fields in range
    r.mask = std::uint32_t(o.mask) & 0xFFu;
    r.sbt_offset = std::uint32_t(o.sbt_offset) & 0xFFFFFFu;
    r.flags = std::uint32_t(o.flags) & 0xFFu;
    r.blas_address = address;
    return r;
}

inline bool same_bytes(const rtas::instance_record& a, const rtas::instance_record& b) {
    return std::memcmp(&a, &b, sizeof a) == 0;
}

struct mode {
    bool coalesce, order;
};
inline constexpr mode all_modes[] = {{false, false}, {true, false}, {false, true}, {true, true}};

// Every one of the 12 positions, each kind of non-finite value: that object alone is rejected, with the message
// naming it, never looked up; its neighbours are written bit for bit.
template <class T>
void check_each_position_rejected() {
    const std::uint32_t bad[] = {0x7f800000u, 0xff800000u, 0x7fc00000u, 0xffc00000u, 0x7f800001u, 0xffffffffu};
    flat::mesh m{.id = 1, .surfaces = {}, .buffers = {}};
    for (const mode md : all_modes)
        for (int pos = 0; pos < 12; ++pos)
            for (const std::uint32_t b : bad) {
                CAPTURE(md.coalesce);
                CAPTURE(md.order);
                CAPTURE(pos);
                CAPTURE(b);
                scene<T> sc;
                sc.objects.resize(3);
                for (std::size_t i = 0; i < 3; ++i) {
                    sc.objects[i].mesh = &m;
                    set_identity_at(sc.objects[i].transform, float(i));
                    sc.objects[i].custom_index = i;
                }
                at(sc.objects[1].transform, pos / 4, pos % 4) = from_bits(b);
                rtas::tlas_packer p({.coalesce = md.coalesce, .spatial_order = md.order});
                std::vector<rtas::instance_record> out(3);
                std::size_t lookups = 0;
                auto s = p.pack(sc, out, [&](const flat::mesh*) { ++lookups; return rtas::blas_ref{true, 0x100}; });
                REQUIRE(s);
                CHECK(s->visited == 3);
                CHECK(s->rejected == 1);
                CHECK(s->written == 2);
                CHECK(lookups == 2);
                CHECK(p.first_rejection().code == rtas::errc::non_finite_transform);
                CHECK(p.first_rejection().message == "render object 1: transform holds NaN or infinity");
                CHECK(same_bytes(out[0], reference(sc.objects[0], 0x100)));
                CHECK(same_bytes(out[1], reference(sc.objects[2], 0x100)));
            }
}

// Random bit patterns (a quarter of the floats with every exponent bit set, the rest anything else: denormals,
// -0, the largest finite values, payload-carrying patterns): accepted exactly when detail::finite accepts the
// converted transform, and written bit for bit, in input order (plain and coalescing: all records distinct).
template <class T>
void check_random_bits() {
    flat::mesh m{.id = 1, .surfaces = {}, .buffers = {}};
    std::uint64_t st = 0x9e3779b97f4a7c15ull;
    auto rnd = [&] { st = st * 6364136223846793005ull + 1442695040888963407ull; return std::uint32_t(st >> 32); };
    const std::uint32_t edges[] = {0x7f7fffffu, 0xff7fffffu, 0x00000001u, 0x807fffffu, 0x80000000u,
                                   0x3f807fffu, 0x7f00ffffu, 0x7effffffu, 0x00800000u, 0xff7f7fffu};
    scene<T> sc;
    sc.objects.resize(4000);
    std::size_t expected_rejections = 0;
    for (std::size_t i = 0; i < sc.objects.size(); ++i) {
        auto& o = sc.objects[i];
        o.mesh = &m;
        o.custom_index = i;
        set_identity_at(o.transform, 0.0f);
        for (int k = 0; k < 12; ++k) {
            std::uint32_t b = rnd();
            const std::uint32_t kind = rnd() % 16;
            if (kind < 2) b |= 0x7f800000u;                      // non-finite (rare enough that most objects pass)
            else if (kind < 5) b = edges[rnd() % std::size(edges)];
            else if ((b & 0x7f800000u) == 0x7f800000u) b &= 0xbfffffffu; // keep the rest finite
            if (i % 8 != 0) b = (b & 0x7f800000u) == 0x7f800000u ? 0x3f800000u : b; // 7 in 8 objects: all finite
            at(o.transform, k / 4, k % 4) = from_bits(b);
        }
        if constexpr (std::is_same_v<T, glm::mat4>) {
            // The bottom row is ignored: never a reason to reject.
            o.transform[0][3] = from_bits(0x7fc00000u);
            o.transform[3][3] = from_bits(0xff800000u);
        }
        expected_rejections += !rtas::detail::finite(rtas::to_transform(o.transform));
    }
    REQUIRE(expected_rejections > 100);
    REQUIRE(expected_rejections < sc.objects.size() / 4);
    for (const bool coalesce : {false, true}) {
        CAPTURE(coalesce);
        rtas::tlas_packer p({.coalesce = coalesce});
        std::vector<rtas::instance_record> out(sc.objects.size());
        auto s = p.pack(sc, out, [](const flat::mesh*) { return rtas::blas_ref{true, 0x100}; });
        REQUIRE(s);
        CHECK(s->rejected == expected_rejections);
        CHECK(s->written + s->rejected == sc.objects.size());
        std::size_t w = 0, mismatches = 0;
        for (const auto& o : sc.objects) {
            if (!rtas::detail::finite(rtas::to_transform(o.transform))) continue;
            REQUIRE(w < s->written);
            mismatches += !same_bytes(out[w++], reference(o, 0x100));
        }
        CHECK(w == s->written);
        CHECK(mismatches == 0);
    }
}

// The plain pass's two ways of writing: non-temporal stores (the span's start 64-byte aligned, the option on) and
// plain stores (the option off, or a start 16 bytes past a line). Over objects of T cycling through five meshes
// (one never ready, one answered with address 0), with a non-finite transform now and then: the same records,
// stats, order key, rejection and lookup calls (once per valid object, in order) every way; with a span too
// small, the same first records and nothing written past the span.
template <class T>
void check_store_kinds() {
    std::vector<flat::mesh> ms(5);
    for (std::uint64_t i = 0; i < ms.size(); ++i) ms[i] = flat::mesh{.id = i + 1, .surfaces = {}, .buffers = {}};
    scene<T> sc;
    sc.objects.resize(1000);
    std::size_t valid = 0;
    for (std::size_t i = 0; i < sc.objects.size(); ++i) {
        auto& o = sc.objects[i];
        o.mesh = &ms[(i * 3) % ms.size()];
        set_identity_at(o.transform, float(i));
        at(o.transform, 1, 3) = float(i % 17) * 0.25f;
        o.custom_index = i;
        if (i % 101 == 7) at(o.transform, 2, 2) = std::numeric_limits<float>::quiet_NaN();
        else ++valid;
    }
    // Mesh 4 is not ready, mesh 5 answers ready with address 0 (rejected).
    auto answer = [](const flat::mesh* m) {
        return m->id == 4 ? rtas::blas_ref{false, 0} : rtas::blas_ref{true, m->id == 5 ? 0 : m->id << 16};
    };
    // Room for 1000 records plus one line before and after, 64-byte aligned; records are placed at a line
    // (offset 64) or 16 bytes past one (offset 80), the rest of the storage filled with a marker byte.
    struct alignas(64) storage {
        unsigned char bytes[64 * 1002];
    };
    const auto st = std::make_unique<storage>();
    static constexpr unsigned char marker = 0xA5;
    struct run {
        rtas::pack_stats stats;
        std::vector<rtas::instance_record> records;
        std::vector<std::uint64_t> calls;
        std::string rejection;
        bool marker_kept = false;
    };
    auto pack = [&](bool non_temporal, std::size_t offset, std::size_t room) {
        std::memset(st->bytes, marker, sizeof st->bytes);
        auto* first = reinterpret_cast<rtas::instance_record*>(st->bytes + offset);
        run r;
        rtas::tlas_packer p({.coalesce = false, .non_temporal_stores = non_temporal});
        auto look = [&](const flat::mesh* m) { r.calls.push_back(m->id); return answer(m); };
        (void)p.pack(sc, std::span<rtas::instance_record>(first, room), look);
        r.stats = p.stats();
        r.rejection = p.first_rejection().message;
        r.records.assign(first, first + r.stats.written);
        const unsigned char* const bytes = st->bytes;
        const unsigned char* const written_end = bytes + offset + r.stats.written * sizeof(rtas::instance_record);
        const auto is_marker = [](unsigned char b) { return b == marker; };
        r.marker_kept = std::all_of(bytes, bytes + offset, is_marker) &&
                        std::all_of(written_end, bytes + sizeof st->bytes, is_marker);
        return r;
    };
    for (const std::size_t room : {std::size_t(1000), std::size_t(100)}) {
        CAPTURE(room);
        const run streamed = pack(true, 64, room);
        REQUIRE(streamed.stats.written > 0);
        CHECK(streamed.stats.rejected > 0);
        CHECK(streamed.stats.skipped_not_ready > 0);
        CHECK(streamed.marker_kept);
        // Once per valid object, in input order, whatever was written.
        CHECK(streamed.calls.size() == valid);
        std::vector<std::uint64_t> expected_calls;
        for (const auto& o : sc.objects)
            if (rtas::detail::finite(rtas::to_transform(o.transform))) expected_calls.push_back(o.mesh->id);
        CHECK(streamed.calls == expected_calls);
        // Bit for bit the reference records of the objects that yield one.
        std::size_t w = 0, mismatches = 0;
        for (const auto& o : sc.objects) {
            if (w == streamed.stats.written) break;
            const rtas::blas_ref ref = answer(o.mesh);
            if (!rtas::detail::finite(rtas::to_transform(o.transform)) || !ref.ready || ref.address == 0) continue;
            mismatches += !same_bytes(streamed.records[w++], reference(o, ref.address));
        }
        CHECK(w == streamed.stats.written);
        CHECK(mismatches == 0);
        for (const auto& [non_temporal, offset] : {std::pair{false, std::size_t(64)}, std::pair{true, std::size_t(80)}}) {
            CAPTURE(non_temporal);
            CAPTURE(offset);
            const run plain = pack(non_temporal, offset, room);
            CHECK(plain.marker_kept);
            CHECK(plain.calls == streamed.calls);
            CHECK(plain.rejection == streamed.rejection);
            CHECK(plain.stats.visited == streamed.stats.visited);
            CHECK(plain.stats.written == streamed.stats.written);
            CHECK(plain.stats.required == streamed.stats.required);
            CHECK(plain.stats.overflow == streamed.stats.overflow);
            CHECK(plain.stats.skipped_not_ready == streamed.stats.skipped_not_ready);
            CHECK(plain.stats.rejected == streamed.stats.rejected);
            CHECK(plain.stats.order_key == streamed.stats.order_key);
            REQUIRE(plain.records.size() == streamed.records.size());
            CHECK(std::memcmp(plain.records.data(), streamed.records.data(),
                              plain.records.size() * sizeof(rtas::instance_record)) == 0);
        }
    }
}

} // namespace packer_checks

TEST_CASE_TEMPLATE("per-object checks: non-temporal stores (aligned span) and plain stores (option off, or a span 16 "
                   "bytes past a line) write the same records, stats and lookups, nothing past the span",
                   T, rtas::transform3x4, VkTransformMatrixKHR, float[3][4], float[12], std::array<float, 12>, glm::mat4) {
    packer_checks::check_store_kinds<T>();
}

TEST_CASE("per-object checks: the default row policy's stream() writes store()'s 64 bytes") {
    alignas(64) unsigned char streamed[64], stored[64];
    std::uint64_t st = 3;
    auto rnd = [&] { st = st * 6364136223846793005ull + 1442695040888963407ull; return std::uint32_t(st >> 32); };
    std::size_t mismatches = 0;
    for (int i = 0; i < 1000; ++i) {
        rtas::transform3x4 t;
        for (int k = 0; k < 12; ++k) t.m[k / 4][k % 4] = packer_checks::from_bits(rnd());
        const auto rows = rtas::detail::default_rows::load(t);
        const std::uint64_t fields = (std::uint64_t(rnd()) << 32) | rnd(), address = (std::uint64_t(rnd()) << 32) | rnd();
        rtas::detail::default_rows::stream(streamed, rows, fields, address);
        rtas::detail::default_rows::stream_fence();
        rtas::detail::default_rows::store(stored, rows, fields, address);
        mismatches += std::memcmp(streamed, stored, sizeof stored) != 0;
    }
    CHECK(mismatches == 0);
    CHECK(rtas::tlas_packer_create_info{}.non_temporal_stores);
}

TEST_CASE_TEMPLATE("per-object checks: a non-finite value in any of the 12 positions rejects that object alone, same "
                   "message, every mode",
                   T, rtas::transform3x4, VkTransformMatrixKHR, float[3][4], float[12], std::array<float, 12>, glm::mat4) {
    packer_checks::check_each_position_rejected<T>();
}

TEST_CASE_TEMPLATE("per-object checks: random bit patterns are accepted exactly when finite, and written bit for bit",
                   T, rtas::transform3x4, VkTransformMatrixKHR, float[3][4], float[12], std::array<float, 12>, glm::mat4) {
    packer_checks::check_random_bits<T>();
}

TEST_CASE("per-object checks: glm's bottom row is ignored; the other 12 follow the transpose") {
    flat::mesh m{.id = 1, .surfaces = {}, .buffers = {}};
    packer_checks::scene<glm::mat4> sc;
    sc.objects.resize(1);
    sc.objects[0].mesh = &m;
    for (int c = 0; c < 4; ++c)
        for (int r = 0; r < 4; ++r) sc.objects[0].transform[c][r] = float(10 * r + c);
    sc.objects[0].transform[0][3] = std::numeric_limits<float>::infinity();
    sc.objects[0].transform[1][3] = std::numeric_limits<float>::quiet_NaN();
    for (const auto md : packer_checks::all_modes) {
        rtas::tlas_packer p({.coalesce = md.coalesce, .spatial_order = md.order});
        std::vector<rtas::instance_record> out(1);
        auto s = p.pack(sc, out, [](const flat::mesh*) { return rtas::blas_ref{true, 0x100}; });
        REQUIRE(s);
        REQUIRE(s->written == 1);
        for (int r = 0; r < 3; ++r)
            for (int c = 0; c < 4; ++c) CHECK(out[0].transform.m[r][c] == float(10 * r + c));
    }
}

TEST_CASE("per-object checks: each field at its width's limit passes, one past it (or far past) is rejected with "
          "all four values named; a non-finite transform is reported first") {
    flat::mesh m{.id = 1, .surfaces = {}, .buffers = {}};
    using obj = packer_checks::object<rtas::transform3x4>;
    struct fields {
        std::uint64_t custom, sbt, mask, flags;
        bool ok;
    };
    const fields cases[] = {
        {(1u << 24) - 1, (1u << 24) - 1, 0xFF, 0xFF, true},
        {0, 0, 0, 0, true},
        {1u << 24, 0, 0xFF, 0, false},
        {0, 1u << 24, 0xFF, 0, false},
        {0, 0, 0x100, 0, false},
        {0, 0, 0xFF, 0x100, false},
        {1ull << 32, 0, 0xFF, 0, false},
        {0, 1ull << 40, 0xFF, 0, false},
        {0, 0, 1ull << 63, 0, false},
        {0, 0, 0xFF, ~0ull, false},
    };
    for (const auto md : packer_checks::all_modes) {
        for (const fields& f : cases) {
            CAPTURE(md.coalesce);
            CAPTURE(md.order);
            CAPTURE(f.custom);
            CAPTURE(f.sbt);
            CAPTURE(f.mask);
            CAPTURE(f.flags);
            packer_checks::scene<rtas::transform3x4> sc;
            obj o{.mesh = &m, .transform = test::translation(1, 2, 3)};
            sc.objects = {o, o, o};
            sc.objects[0].transform = test::translation(0, 0, 0);
            sc.objects[1].custom_index = f.custom;
            sc.objects[1].sbt_offset = f.sbt;
            sc.objects[1].mask = f.mask;
            sc.objects[1].flags = f.flags;
            rtas::tlas_packer p({.coalesce = md.coalesce, .spatial_order = md.order});
            std::vector<rtas::instance_record> out(3);
            std::size_t lookups = 0;
            auto look = [&](const flat::mesh*) { ++lookups; return rtas::blas_ref{true, 0x100}; };
            auto s = p.pack(sc, out, look);
            REQUIRE(s);
            CHECK(s->rejected == (f.ok ? 0u : 1u));
            CHECK(lookups == (f.ok ? 3u : 2u));
            if (f.ok) {
                CHECK(p.first_rejection().code == rtas::errc::ok);
                const auto it = std::find_if(out.begin(), out.begin() + std::ptrdiff_t(s->written),
                                             [](const rtas::instance_record& r) { return r.mask != 0xFF || r.sbt_offset != 0 || r.custom_index != 0; });
                if (f.custom || f.sbt || f.mask != 0xFF || f.flags) {
                    REQUIRE(it != out.begin() + std::ptrdiff_t(s->written));
                    CHECK(packer_checks::same_bytes(*it, packer_checks::reference(sc.objects[1], 0x100)));
                }
            } else {
                CHECK(p.first_rejection().code == rtas::errc::out_of_range);
                CHECK(p.first_rejection().message ==
                      "render object 1: custom index " + std::to_string(f.custom) + ", SBT offset " +
                          std::to_string(f.sbt) + ", mask " + std::to_string(f.mask) + ", flags " +
                          std::to_string(f.flags) + " (custom index and SBT offset have 24 bits, mask and flags 8)");
                // The same object with a NaN as well: rejected once, as non-finite.
                sc.objects[1].transform.m[2][1] = std::numeric_limits<float>::quiet_NaN();
                s = p.pack(sc, out, look);
                REQUIRE(s);
                CHECK(s->rejected == 1);
                CHECK(p.first_rejection().code == rtas::errc::non_finite_transform);
                CHECK(p.first_rejection().message == "render object 1: transform holds NaN or infinity");
            }
        }
    }
}

// The plain pass counts objects by iterator distance on a random-access range and by a counter otherwise; the
// indices in messages and the counts must agree either way, with rejections, not-ready meshes, a zero address
// and overflow mixed in.
template <template <class...> class Container>
void check_counts_and_indices() {
    std::vector<flat::mesh> ms(3);
    for (std::uint64_t i = 0; i < ms.size(); ++i) ms[i] = flat::mesh{.id = i + 1, .surfaces = {}, .buffers = {}};
    // mesh 0 ready at 0x100, mesh 1 not ready, mesh 2 answers ready with address 0.
    auto look = [](const flat::mesh* m) {
        return m->id == 1 ? rtas::blas_ref{true, 0x100} : m->id == 2 ? rtas::blas_ref{false, 0} : rtas::blas_ref{true, 0};
    };
    for (const auto md : packer_checks::all_modes) {
        CAPTURE(md.coalesce);
        CAPTURE(md.order);
        packer_checks::scene<std::array<float, 12>, Container> sc;
        // index: 0 ok, 1 not ready, 2 ok, 3 NaN, 4 ok, 5 address 0, 6 custom out of range, 7 ok, 8 ok, 9 ok
        const int kind[] = {0, 1, 0, 3, 0, 2, 4, 0, 0, 0};
        std::size_t i = 0;
        for (const int k : kind) {
            packer_checks::object<std::array<float, 12>> o;
            o.mesh = &ms[k == 1 ? 1 : k == 2 ? 2 : 0];
            o.transform = {1, 0, 0, float(i), 0, 1, 0, 0, 0, 0, 1, 0};
            if (k == 3) o.transform[6] = std::numeric_limits<float>::quiet_NaN();
            if (k == 4) o.custom_index = 1u << 24;
            sc.objects.push_back(o);
            ++i;
        }
        rtas::tlas_packer p({.coalesce = md.coalesce, .spatial_order = md.order});
        std::vector<rtas::instance_record> buf(8);
        auto s = p.pack(sc, std::span(buf).first(4), look); // 6 valid records, room for 4
        REQUIRE_FALSE(s);
        CHECK(s.code() == rtas::errc::capacity_exceeded);
        const rtas::pack_stats& st = p.stats();
        CHECK(st.visited == 10);
        CHECK(st.skipped_not_ready == 1);
        CHECK(st.rejected == 3);
        CHECK(st.written == 4);
        CHECK(st.overflow == 2);
        CHECK(st.required == 6);
        CHECK(p.first_rejection().message == "render object 3: transform holds NaN or infinity");
        // Without the NaN the first rejection is the zero address at index 5.
        auto it = sc.objects.begin();
        std::advance(it, 3);
        it->transform[6] = 0.0f;
        s = p.pack(sc, std::span(buf).first(8), look);
        REQUIRE(s);
        CHECK(s->written == 7);
        CHECK(p.first_rejection().message == "render object 5: lookup answered ready with BLAS address 0");
        it = sc.objects.begin();
        std::advance(it, 5);
        it->mesh = &ms[0];
        s = p.pack(sc, std::span(buf).first(8), look);
        REQUIRE(s);
        CHECK(s->written == 8);
        CHECK(p.first_rejection().code == rtas::errc::out_of_range);
        CHECK(p.first_rejection().message.rfind("render object 6: ", 0) == 0);
    }
}

TEST_CASE("per-object checks: counts and message indices over a random-access range (vector) and a bidirectional "
          "one (list)") {
    check_counts_and_indices<std::vector>();
    check_counts_and_indices<std::list>();
}

namespace packer_checks {
// Random-access objects whose end is a sentinel without a distance (only ==): counted in the loop.
struct unsized_end {
    const object<rtas::transform3x4>* end = nullptr;
    friend bool operator==(const object<rtas::transform3x4>* p, unsized_end s) { return p == s.end; }
};
struct unsized_scene {
    std::vector<object<rtas::transform3x4>> objects;
};
} // namespace packer_checks

template <>
struct rtas::draw_traits<packer_checks::unsized_scene> {
    static auto objects(const packer_checks::unsized_scene& s) {
        return std::ranges::subrange(s.objects.data(), packer_checks::unsized_end{s.objects.data() + s.objects.size()});
    }
    static const flat::mesh* mesh(const packer_checks::object<rtas::transform3x4>& o) { return o.mesh; }
    static const rtas::transform3x4& transform(const packer_checks::object<rtas::transform3x4>& o) { return o.transform; }
};

TEST_CASE("per-object checks: a random-access range whose end has no distance is counted object by object") {
    using range = decltype(rtas::draw_traits<packer_checks::unsized_scene>::objects(packer_checks::unsized_scene{}));
    static_assert(std::ranges::random_access_range<range> && !std::ranges::sized_range<range>);
    flat::mesh m{.id = 1, .surfaces = {}, .buffers = {}};
    packer_checks::unsized_scene sc;
    for (int i = 0; i < 5; ++i) sc.objects.push_back({.mesh = &m, .transform = test::translation(float(i), 0, 0)});
    sc.objects[3].transform.m[0][0] = std::numeric_limits<float>::infinity();
    for (const auto md : packer_checks::all_modes) {
        rtas::tlas_packer p({.coalesce = md.coalesce, .spatial_order = md.order});
        std::vector<rtas::instance_record> out(5);
        auto s = p.pack(sc, out, [](const flat::mesh*) { return rtas::blas_ref{true, 0x100}; });
        REQUIRE(s);
        CHECK(s->visited == 5);
        CHECK(s->written == 4);
        CHECK(p.first_rejection().message == "render object 3: transform holds NaN or infinity");
    }
}

TEST_CASE("per-object checks: the lookup runs once per valid object, in order, and each answer is used for its "
          "object only (alternating meshes, a mesh that turns not-ready mid-pack)") {
    std::vector<flat::mesh> ms(2);
    for (std::uint64_t i = 0; i < ms.size(); ++i) ms[i] = flat::mesh{.id = i + 1, .surfaces = {}, .buffers = {}};
    packer_checks::scene<rtas::transform3x4> sc;
    // a a b a b b a a: a is ready for its first three lookups, then not ready (evicted by the lookup itself).
    for (const int k : {0, 0, 1, 0, 1, 1, 0, 0})
        sc.objects.push_back({.mesh = &ms[std::size_t(k)], .transform = test::translation(float(sc.objects.size()), 0, 0)});
    for (const auto md : packer_checks::all_modes) {
        CAPTURE(md.coalesce);
        CAPTURE(md.order);
        std::vector<std::uint64_t> calls;
        std::size_t a_answers = 0;
        auto look = [&](const flat::mesh* m) {
            calls.push_back(m->id);
            if (m->id == 1) return ++a_answers <= 3 ? rtas::blas_ref{true, 0xA00} : rtas::blas_ref{false, 0};
            return rtas::blas_ref{true, 0xB00};
        };
        rtas::tlas_packer p({.coalesce = md.coalesce, .spatial_order = md.order});
        std::vector<rtas::instance_record> out(8);
        auto s = p.pack(sc, out, look);
        REQUIRE(s);
        CHECK(calls == std::vector<std::uint64_t>{1, 1, 2, 1, 2, 2, 1, 1});
        CHECK(s->skipped_not_ready == 2);
        REQUIRE(s->written == 6);
        // Each written record carries its own object's address (the translation names the object).
        for (std::size_t i = 0; i < s->written; ++i) {
            const auto src = std::size_t(out[i].transform.m[0][3]);
            CHECK(out[i].blas_address == (sc.objects[src].mesh == &ms[0] ? 0xA00u : 0xB00u));
            CHECK(src != 6);
            CHECK(src != 7);
        }
    }
}

TEST_CASE("order_key: the plain pass's running position products give the key the coalescing pass computes") {
    std::vector<flat::mesh> ms(5);
    for (std::uint64_t i = 0; i < ms.size(); ++i) ms[i] = flat::mesh{.id = i + 1, .surfaces = {}, .buffers = {}};
    packer_checks::scene<rtas::transform3x4> sc;
    for (std::size_t i = 0; i < 3000; ++i) {
        packer_checks::object<rtas::transform3x4> o{.mesh = &ms[(i * 7) % ms.size()], .transform = test::translation(float(i), 1, 2)};
        if (i % 97 == 5) o.transform.m[1][1] = std::numeric_limits<float>::infinity(); // rejected: no slot
        sc.objects.push_back(o);
    }
    auto look = [](const flat::mesh* m) { return m->id == 3 ? rtas::blas_ref{false, 0} : rtas::blas_ref{true, m->id << 12}; };
    rtas::tlas_packer plain({.coalesce = false}), coalescing({.coalesce = true});
    for (const std::size_t room : {std::size_t(3000), std::size_t(1000)}) {
        CAPTURE(room);
        std::vector<rtas::instance_record> a(room), b(room);
        (void)plain.pack(sc, a, look);
        (void)coalescing.pack(sc, b, look);
        CHECK(plain.stats().written == coalescing.stats().written);
        CHECK(plain.stats().coalesced == 0);
        CHECK(coalescing.stats().coalesced == 0);
        CHECK(plain.stats().order_key == coalescing.stats().order_key);
        CHECK(plain.stats().order_key != 0);
        CHECK(std::memcmp(a.data(), b.data(), plain.stats().written * sizeof(rtas::instance_record)) == 0);
    }
}

TEST_CASE("order_key: swapping two BLAS between slots, or one BLAS for a neighbour one bit away, changes it") {
    constexpr std::size_t n = 48;
    std::vector<flat::mesh> ms(n);
    for (std::uint64_t i = 0; i < n; ++i) ms[i] = flat::mesh{.id = i, .surfaces = {}, .buffers = {}};
    // Sub-allocated neighbours: addresses 256 bytes apart, many differing in a single bit.
    auto look = [](const flat::mesh* m) { return rtas::blas_ref{true, 0x4000'0000ull + (m->id << 8)}; };
    packer_checks::scene<rtas::transform3x4> sc;
    for (std::size_t i = 0; i < n; ++i) sc.objects.push_back({.mesh = &ms[i], .transform = test::translation(float(i), 0, 0)});
    for (const bool coalesce : {false, true}) {
        CAPTURE(coalesce);
        rtas::tlas_packer p({.coalesce = coalesce});
        std::vector<rtas::instance_record> out(n);
        const std::uint64_t base = p.pack(sc, out, look)->order_key;
        std::size_t unchanged = 0;
        for (std::size_t i = 0; i < n; ++i)
            for (std::size_t j = i + 1; j < n; ++j) {
                std::swap(sc.objects[i].mesh, sc.objects[j].mesh);
                unchanged += p.pack(sc, out, look)->order_key == base;
                std::swap(sc.objects[i].mesh, sc.objects[j].mesh);
            }
        for (std::size_t i = 0; i < n; ++i)
            for (std::size_t j = 0; j < n; ++j) {
                if (i == j) continue;
                const flat::mesh* was = sc.objects[i].mesh;
                sc.objects[i].mesh = &ms[j]; // two slots now share a BLAS
                unchanged += p.pack(sc, out, look)->order_key == base;
                sc.objects[i].mesh = was;
            }
        CHECK(unchanged == 0);
        CHECK(p.pack(sc, out, look)->order_key == base);
    }
}

#endif // RTAS_TESTS_CPU_PACKER_CHECKS_HPP
