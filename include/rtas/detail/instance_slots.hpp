#ifndef RTAS_DETAIL_INSTANCE_SLOTS_HPP
#define RTAS_DETAIL_INSTANCE_SLOTS_HPP

// Internal: the retained instance set's slot layout. The dense record array (the TLAS's instance buffer), and per
// slot its owner (an instance node index, or npos for a dead hole) and the owner's mesh entry (so that a pass over the
// slots in slot order touches memory sequentially: an active record's transform is its owner's), the free dead slots,
// the changed slots (dirty_bitmap) and the state rtas::decide reads: what was built (count, each slot's activity and
// box) and how far it has drifted (dead holes, activity flips, summed box growth). collect() decides, rebuilds when
// told to (compacting dead holes away and ordering the live instances along a Morton curve of their translations,
// detail::spatial_order) and answers the changed runs; stage() copies them out.
//
// The set stays the source of the rest of what a slot must hold: each call that writes records takes a Source with
//   bool hole(owner)                                   no instance (npos), or its mesh has no ready BLAS
//   instance_record record(owner, const transform3x4& t)  what the slot must hold with transform t (a hole: t's point)
//   const transform3x4& transform(owner, const instance_record& now)  the owner's transform, the slot holding now:
//                                                      now's own for an active record or a dead hole (its point)
//   bool hold(owner, const transform3x4& t)            a waiting owner (its mesh not ready) is now at t, which the
//                                                      record cannot keep (a point); false if it was there already
//   centred_box bounds(owner)                          the owner's mesh's object-space box (zero: unknown)
//   bool mesh_ready(mesh), const centred_box& mesh_box(mesh)   a mesh entry's readiness and object-space box
//   void moved(owner, slot)                            a rebuild moved the owner to slot
// Allocation: reserve() allocates first and commits by swaps; collect allocates only for a rebuild past the peak.

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <new>
#include <span>
#include <string>
#include <vector>

#include "rtas/aabb.hpp"
#include "rtas/config.hpp"
#include "rtas/detail/dirty_bitmap.hpp"
#include "rtas/detail/prefetch.hpp"
#include "rtas/detail/spatial_order.hpp"
#include "rtas/detail/transform_rows.hpp"
#include "rtas/instance_decision.hpp"
#include "rtas/instance_record.hpp"
#include "rtas/instance_types.hpp"
#include "rtas/result.hpp"

// The per-slot move, inlined into the loops that call it (a call per slot would keep the summed growth in memory).
#if defined(__GNUC__) || defined(__clang__)
#  define RTAS_SLOTS_INLINE [[gnu::always_inline]] inline
#else
#  define RTAS_SLOTS_INLINE inline
#endif

namespace rtas::detail {

// A hole's transform: the point at t's translation (the linear part collapsed to 0), so it stays where its
// instance was and has no extent.
inline transform3x4 hole_transform(const transform3x4& t) noexcept {
    return transform3x4{{{0, 0, 0, t.m[0][3]}, {0, 0, 0, t.m[1][3]}, {0, 0, 0, t.m[2][3]}}};
}

// std::allocator with a fixed alignment: the record array starts on a cache line, so that each 64-byte record is one
// line (a random record write then moves one line, not two).
template <class T, std::size_t Align>
struct aligned_allocator {
    using value_type = T;
    template <class U>
    struct rebind {
        using other = aligned_allocator<U, Align>;
    };
    aligned_allocator() noexcept = default;
    template <class U>
    aligned_allocator(const aligned_allocator<U, Align>&) noexcept {}
    T* allocate(std::size_t n) { return static_cast<T*>(::operator new(n * sizeof(T), std::align_val_t{Align})); }
    void deallocate(T* p, std::size_t) noexcept { ::operator delete(p, std::align_val_t{Align}); }
    template <class U>
    friend bool operator==(const aligned_allocator&, const aligned_allocator<U, Align>&) noexcept { return true; }
};

class instance_slots {
public:
    static constexpr std::uint32_t npos = 0xFFFFFFFFu;

    // Room for n slots: every per-slot array grows before any is replaced (unchanged on bad_alloc).
    void reserve(std::size_t n) {
        if (n <= records_.size()) return;
        std::size_t cap = std::max<std::size_t>(records_.size() * 2, 64);
        while (cap < n) cap *= 2;
        record_array rec(records_);
        rec.resize(cap);
        std::vector<slot_state> st(slot_);
        st.resize(cap);
        std::vector<built_state> bu(built_);
        bu.resize(cap);
        std::vector<float> gr(growth_);
        gr.resize(cap, 0.0f);
        std::vector<std::uint32_t> by(by_slot_);
        by.resize(cap, npos);
        dirty_bitmap d = dirty_.grown(cap);
        free_.reserve(cap);
        records_.swap(rec);
        slot_.swap(st);
        built_.swap(bu);
        growth_.swap(gr);
        by_slot_.swap(by);
        dirty_ = std::move(d);
    }
    // Whether take() needs a new slot (then reserve(slots() + 1) first).
    bool needs_new_slot() const noexcept { return free_.empty(); }
    // A slot for `owner` (of mesh entry `mesh`): a dead one if any, else the next past slots(). Call write() next.
    std::uint32_t take(std::uint32_t owner, std::uint32_t mesh) noexcept {
        std::uint32_t s;
        if (free_.empty()) {
            s = st_.slots++;
        } else {
            s = free_.back();
            free_.pop_back();
            if (s < st_.built_slots) --st_.dead_holes;
        }
        slot_[s].owner = owner;
        slot_[s].mesh = mesh;
        return s;
    }
    // Slot s loses its owner: the newest slot, never built, is dropped (an add and remove within one frame cost
    // nothing); any other becomes a dead hole this frame (a point at its last translation).
    template <class Source>
    void release(std::uint32_t s, const Source& src) noexcept {
        slot_[s].owner = npos;
        if (s + 1 == st_.slots && s >= st_.built_slots) {
            dirty_.clear(s);
            --st_.slots;
        } else {
            free_.push_back(s); // capacity reserved by reserve
            if (s < st_.built_slots) ++st_.dead_holes;
            write(s, src);
        }
    }

    // Rewrites slot s from its owner, whose transform the slot holds (Source::transform); marks it dirty if its
    // bytes changed; keeps the decision's counters.
    template <class Source>
    void write(std::uint32_t s, const Source& src) noexcept {
        write(s, src.transform(slot_[s].owner, records_[s]), src);
    }
    // The same with the owner's transform t given (its mesh's readiness is changing: the record may not hold it).
    template <class Source>
    void write(std::uint32_t s, const transform3x4& t, const Source& src) noexcept {
        const std::uint32_t owner = slot_[s].owner;
        instance_record& cur = records_[s];
        const instance_record r = src.record(owner, t);
        if (std::memcmp(&cur, &r, sizeof r) == 0) return;
        if (s < st_.built_slots) {
            const built_state& q = built_[s];
            const bool was = (cur.blas_address != 0) != q.active;
            const bool now = (r.blas_address != 0) != q.active;
            st_.activity_flips = st_.activity_flips - std::uint32_t(was) + std::uint32_t(now);
            measure(s, r.transform, src);
        }
        cur = r;
        dirty_.mark(s);
    }
    // Slot s's owner's mesh has a new object-space box, its record is unchanged (records hold no box): the slot's
    // growth since the build is measured again with the new box. Nothing to upload; a slot past the build has none.
    template <class Source>
    void remeasure(std::uint32_t s, const Source& src) noexcept {
        if (s < st_.built_slots) measure(s, records_[s].transform, src);
    }
    // Slot s's owner moves to t, nothing else changed (its mesh, fields and readiness are as the record has them):
    // what write() does, for the transform alone; the change of the summed growth is added to `growth` (hand the
    // sum to add_growth()). hole: the owner's mesh has no ready BLAS (the record keeps the point at t's
    // translation, and the caller keeps t: Source::hold); local: its mesh's object-space box. An active record's
    // transform is its owner's, so the transform it already has changes nothing.
    RTAS_SLOTS_INLINE void move(std::uint32_t s, const transform3x4& t, bool hole, const centred_box& local,
                                double& growth) noexcept {
        if (move_record(s, t, hole, local, growth)) dirty_.mark(s);
    }
    // Moves every live slot's owner to ts[owner] (as move() does; dead slots are skipped): one sequential pass over
    // the slots and records in slot order, ts read ahead through the owners (in whatever order they give). Returns
    // the change of the summed growth (hand it to add_growth()).
    template <class Source>
    double move_all(std::span<const transform3x4> ts, const Source& src) noexcept {
        return move_in_slot_order<false>(ts, src);
    }
    // A batch of moves in slot order (set_transforms' route for large batches): stage(s, i) says that slot s's owner
    // moves to ts[i] (a later stage of s replaces it), unstage(s) takes it back, move_staged(ts, src) applies every
    // staged move in one move_in_slot_order pass and unstages all. Allocation-free (reserve sized it).
    void stage(std::uint32_t s, std::uint32_t i) noexcept { by_slot_[s] = i; }
    void unstage(std::uint32_t s) noexcept { by_slot_[s] = npos; }
    template <class Source>
    double move_staged(std::span<const transform3x4> ts, const Source& src) noexcept {
        const double g = move_in_slot_order<true>(ts, src);
        std::fill(by_slot_.begin(), by_slot_.begin() + st_.slots, npos);
        return g;
    }
    // Adds move()'s summed growth changes.
    void add_growth(double delta) noexcept { st_.growth += delta; }
    template <class Source>
    void write_all(const Source& src) noexcept {
        for (std::uint32_t s = 0; s < st_.slots; ++s) write(s, src);
    }
    // Asks for slot s's record and state, which a write() will soon read and change.
    void prefetch(std::uint32_t s) const noexcept {
        detail::prefetch(&records_[s]); // one line: the array is line-aligned
        detail::prefetch(&built_[s]);
        detail::prefetch(reinterpret_cast<const unsigned char*>(&built_[s]) + sizeof(built_state) - 1);
        detail::prefetch(&growth_[s]);
    }
    // Slot s must be uploaded again although its bytes did not change.
    void mark_dirty(std::uint32_t s) noexcept { dirty_.mark(s); }
    // Every record is uploaded again.
    void mark_all_dirty() noexcept { dirty_.mark_all(st_.slots); }
    // The next collect rebuilds, uploading every record.
    void request_rebuild() noexcept {
        dirty_.mark_all(st_.slots);
        st_.rebuild_requested = true;
    }

    // See basic_instance_set::collect. Counts into stats.
    template <class Source>
    result<upload_plan> collect(std::uint64_t frame, const update_policy& policy, bool inactive_holes,
                                instance_set_stats& stats, const Source& src) {
        if (collected_any_ && frame <= last_frame_)
            return make_error(errc::out_of_order, "instance_set::collect: frame " + std::to_string(frame) +
                                                      " is not after the previous collect's frame " +
                                                      std::to_string(last_frame_));
        const build_decision d = decide(policy, status(inactive_holes));
        if (d.action == build_action::rebuild) rebuild(src);
        ranges_.clear();
        std::size_t records = 0;
        if (d.action != build_action::none)
            records = dirty_.drain(st_.slots, [&](std::uint32_t first, std::uint32_t count) {
                ranges_.push_back({first, count});
            });
        collected_any_ = true;
        last_frame_ = frame;
        ++stats.collects;
        switch (d.action) {
        case build_action::none: ++stats.skipped; break;
        case build_action::update: ++stats.updates; ++st_.updates; break;
        case build_action::rebuild: ++stats.rebuilds; st_.updates = 0; break;
        }
        stats.records_uploaded += records;
        stats.bytes_uploaded += records * instance_record_size;
        plan_ = upload_plan{d, st_.slots, std::span<const record_range>(ranges_.data(), ranges_.size()), records,
                            records * instance_record_size};
        return plan_;
    }

    // See basic_instance_set::stage.
    std::size_t stage(std::span<instance_record> out) const noexcept {
        RTAS_ASSERT(out.size() >= plan_.records, "instance_set::stage: the span is smaller than upload_plan::records");
        std::size_t w = 0;
        for (const record_range& r : ranges_) {
            const std::size_t n = std::min<std::size_t>(r.count, out.size() - w);
            std::memcpy(out.data() + w, records_.data() + r.first, n * sizeof(instance_record));
            w += n;
            if (w == out.size()) break;
        }
        return w;
    }

    std::span<const instance_record> records() const noexcept { return {records_.data(), st_.slots}; }
    std::uint32_t slots() const noexcept { return st_.slots; }
    std::uint32_t built_slots() const noexcept { return st_.built_slots; }
    std::size_t dirty_records() const noexcept { return dirty_.count(); }
    instance_set_status status(bool inactive_holes) const noexcept {
        instance_set_status s = st_;
        s.inactive_holes = inactive_holes;
        s.dirty = dirty_.count();
        return s;
    }
    const upload_plan& last_plan() const noexcept { return plan_; }

private:
    // Slots ahead whose transform move_in_slot_order prefetches.
    static constexpr std::uint32_t slot_order_prefetch = 32;

    // Per slot, in three arrays by what a whole-frame move does with them: slot_state (its owner and the owner's
    // mesh entry) is read for every slot, built_state (the box and activity at the build, which the decision
    // compares with) only for a slot whose transform changed, and the box's growth now (growth_) is the one
    // per-slot value a move writes. A pass in which nothing moved then reads 8 bytes of slot state per slot, and
    // one in which everything moved writes back 4.
    struct slot_state {
        std::uint32_t owner = npos; // node index; npos for a dead hole
        std::uint32_t mesh = npos;  // the owner's mesh entry
    };
    struct built_state {
        centred_box box{};   // the slot's record's box at the build
        bool active = false; // its record was active (address != 0) at the build
    };
    using record_array = std::vector<instance_record, aligned_allocator<instance_record, 64>>;

    // Built slot s's growth since the build with its record's transform t (0 for a hole), kept in growth_[s] and in
    // the sum.
    template <class Source>
    void measure(std::uint32_t s, const transform3x4& t, const Source& src) noexcept {
        const std::uint32_t owner = slot_[s].owner;
        const float g = src.hole(owner) ? 0.0f : growth_at(t, src.bounds(owner), built_[s].box);
        st_.growth += double(g) - double(growth_[s]);
        growth_[s] = g;
    }
    // move() without the mark: whether slot s's record changed.
    RTAS_SLOTS_INLINE bool move_record(std::uint32_t s, const transform3x4& t, bool hole, const centred_box& local,
                                       double& growth) noexcept {
        if (hole) return move_hole(records_[s], t);
        return move_active(records_[s], t, local, s < st_.built_slots ? &built_[s].box : nullptr, growth_[s], growth);
    }
    // A hole's move: its growth is 0 and stays 0; activity is unchanged (the address is).
    static bool move_hole(instance_record& cur, const transform3x4& t) noexcept {
        const transform3x4 h = hole_transform(t);
        if (std::memcmp(&cur.transform, &h, sizeof h) == 0) return false;
        cur.transform = h;
        return true;
    }
    // An active record's move to t: the transform compared and stored as three 16-byte rows (with SSE2; the rows
    // stay in registers for the growth); for a built slot (built: its box at the build) whose transform changed,
    // its growth (`grown`) measured again and the change added to `growth`. Whether the record changed.
    RTAS_SLOTS_INLINE static bool move_active(instance_record& cur, const transform3x4& t, const centred_box& local,
                                              const centred_box* built, float& grown, double& growth) noexcept {
        float* rec = &cur.transform.m[0][0]; // 64-byte aligned: the record array's allocator
#if defined(RTAS_DETAIL_ROWS_SSE2)
        const transform_rows r = load_rows(t);
        const auto same = [&](int i) {
            return _mm_cmpeq_epi32(_mm_castps_si128(r.r[i]), _mm_load_si128(reinterpret_cast<const __m128i*>(rec) + i));
        };
        if (_mm_movemask_epi8(_mm_and_si128(_mm_and_si128(same(0), same(1)), same(2))) == 0xFFFF) return false;
        store_rows(r, rec);
        if (built != nullptr) {
            const float g = growth_rows(r, local, *built);
#else
        if (std::memcmp(rec, &t, sizeof t) == 0) return false;
        std::memcpy(rec, &t, sizeof t);
        if (built != nullptr) {
            const float g = growth_at(t, local, *built);
#endif
            growth += double(g) - double(grown);
            grown = g;
        }
        return true;
    }
    template <bool Staged, class Source>
    double move_in_slot_order(std::span<const transform3x4> ts, const Source& src) noexcept {
#if defined(RTAS_DETAIL_ROWS_AVX2)
        if (avx2_rows_supported()) return move_pass_avx2<Staged>(ts, src);
#endif
        return move_pass<Staged>(ts, src);
    }
    // The pass of move_all (Staged false: slot s's owner moves to ts[owner]) and move_staged (true: to
    // ts[by_slot_[s]]), written once: compiled for the baseline target here and for AVX2 below (the same
    // operations, so the same bits; the AVX2 target gives the compiler three-operand forms and broadcast loads).
    // The arrays are read through locals: the stores through float pointers would otherwise reload them per slot.
    template <bool Staged, class Source>
    RTAS_SLOTS_INLINE double move_pass(std::span<const transform3x4> ts, const Source& src) noexcept {
        double growth = 0;
        const std::uint32_t n = st_.slots, built = st_.built_slots;
        const slot_state* const slot = slot_.data();
        const built_state* const box = built_.data();
        const std::uint32_t* const by = by_slot_.data();
        instance_record* const rec = records_.data();
        float* const grown = growth_.data();
        const transform3x4* const t = ts.data();
        const auto index = [&](std::uint32_t s) noexcept {
            if constexpr (Staged) return by[s];
            else return slot[s].owner;
        };
        std::uint64_t changed = 0; // the current 64-slot word's changed slots, marked once per word
        for (std::uint32_t s = 0; s < n; ++s) {
            if (s + slot_order_prefetch < n) {
                const std::uint32_t ahead = index(s + slot_order_prefetch);
                if (ahead != npos) {
                    detail::prefetch(&t[ahead]);
                    detail::prefetch(reinterpret_cast<const unsigned char*>(&t[ahead]) + sizeof(transform3x4) - 1);
                }
            }
            if ((s & 63) == 0 && s != 0) {
                dirty_.mark_word((s >> 6) - 1, changed);
                changed = 0;
            }
            const std::uint32_t i = index(s);
            if (i == npos) continue;
            const std::uint32_t m = slot[s].mesh;
            bool moved;
            if (src.mesh_ready(m)) [[likely]] {
                moved = move_active(rec[s], t[i], src.mesh_box(m), s < built ? &box[s].box : nullptr, grown[s], growth);
            } else {
                if (!src.hold(slot[s].owner, t[i])) continue;
                moved = move_hole(rec[s], t[i]);
            }
            changed |= std::uint64_t(moved) << (s & 63);
        }
        if (n != 0) dirty_.mark_word((n - 1) >> 6, changed);
        return growth;
    }
#if defined(RTAS_DETAIL_ROWS_AVX2)
    template <bool Staged, class Source>
    RTAS_DETAIL_TARGET_AVX2 double move_pass_avx2(std::span<const transform3x4> ts, const Source& src) noexcept {
        return move_pass<Staged>(ts, src);
    }
#endif

    // Compacts dead slots away, orders the live instances along a Morton curve of their translations, rewrites
    // every record and marks all dirty; the build-time state (boxes, activity, counts) starts again.
    template <class Source>
    void rebuild(const Source& src) {
        live_.clear();
        spatial_.grow(st_.slots);
        for (std::uint32_t s = 0; s < st_.slots; ++s) {
            if (slot_[s].owner == npos) continue;
            spatial_.put(live_.size(), records_[s].transform); // a hole keeps its owner's translation too
            live_.push_back(s);
        }
        const auto live_slots = static_cast<std::uint32_t>(live_.size());
        spatial_.sort(live_slots);
        // New layout: slot i is the i-th live slot along the curve. perm_[i] is the old slot new slot i takes (the
        // dead ones fill the end, so that it is a permutation), applied to the states and records in place, one
        // cycle at a time (perm_[i] = i once slot i holds its own).
        const std::vector<std::uint32_t>& order = spatial_.order();
        perm_.resize(st_.slots);
        for (std::uint32_t i = 0; i < live_slots; ++i) perm_[i] = live_[order[i]];
        for (std::uint32_t s = 0, i = live_slots; s < st_.slots; ++s)
            if (slot_[s].owner == npos) perm_[i++] = s;
        for (std::uint32_t i = 0; i < st_.slots; ++i) {
            if (perm_[i] == i) continue;
            const slot_state first = slot_[i];
            const instance_record first_record = records_[i];
            std::uint32_t j = i;
            for (;;) {
                const std::uint32_t k = perm_[j];
                perm_[j] = j;
                if (k == i) {
                    slot_[j] = first;
                    records_[j] = first_record;
                    break;
                }
                slot_[j] = slot_[k];
                records_[j] = records_[k];
                j = k;
            }
        }
        for (std::uint32_t i = 0; i < live_slots; ++i) src.moved(slot_[i].owner, i);
        // Dirty bits of dropped slots are cleared by the drain (they lie at or past the new slot count).
        for (std::uint32_t s = live_slots; s < st_.slots; ++s) {
            slot_[s].owner = npos;
            dirty_.clear(s);
        }
        st_.slots = live_slots;
        free_.clear();
        for (std::uint32_t s = 0; s < st_.slots; ++s) {
            const std::uint32_t owner = slot_[s].owner;
            records_[s] = src.record(owner, src.transform(owner, records_[s]));
            dirty_.mark(s);
        }
        // Build-time state.
        st_.built = true;
        st_.rebuild_requested = false;
        st_.built_slots = st_.slots;
        st_.dead_holes = 0;
        st_.activity_flips = 0;
        st_.growth = 0;
        aabb scene{};
        double sum = 0;
        for (std::uint32_t s = 0; s < st_.slots; ++s) {
            const instance_record& r = records_[s];
            built_state& q = built_[s];
            q.active = r.blas_address != 0;
            q.box = transform_box(r.transform, src.bounds(slot_[s].owner));
            growth_[s] = 0;
            // Its half-perimeter, capped as every measure is (a huge transform's box has an infinite extent).
            sum += capped(2.0 * (double(q.box.e[0]) + double(q.box.e[1]) + double(q.box.e[2])));
            scene = join(scene, to_aabb(q.box));
        }
        st_.built_extent = sum + half_perimeter(scene);
    }

    record_array records_;                  // [0, slots) in use; its size is the slot capacity
    std::vector<slot_state> slot_;          // per slot; its size is the slot capacity
    std::vector<built_state> built_;        // per built slot (rebuild sets it); its size is the slot capacity
    std::vector<float> growth_;             // per built slot: box_growth of its record against built_[s].box (0
                                            // for a hole); its size is the slot capacity
    std::vector<std::uint32_t> free_;       // dead slots a new instance may take
    std::vector<std::uint32_t> by_slot_;    // per slot: the staged move's transform index, or npos; its size is the
                                            // slot capacity
    dirty_bitmap dirty_;
    std::vector<record_range> ranges_;      // the last collect's runs
    spatial_order spatial_;                 // rebuild scratch: the live instances' Morton order
    std::vector<std::uint32_t> live_;       // rebuild scratch: the live slots in slot order
    std::vector<std::uint32_t> perm_;       // rebuild scratch: the old slot each new slot takes
    upload_plan plan_{};
    instance_set_status st_{};              // what decide reads (dirty and inactive_holes filled by status())
    std::uint64_t last_frame_ = 0;
    bool collected_any_ = false;
};

} // namespace rtas::detail

#undef RTAS_SLOTS_INLINE

#endif // RTAS_DETAIL_INSTANCE_SLOTS_HPP
