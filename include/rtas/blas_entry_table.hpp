#ifndef RTAS_BLAS_ENTRY_TABLE_HPP
#define RTAS_BLAS_ENTRY_TABLE_HPP

// The BLAS cache's entries: dense slots addressed by blas_handle {index, generation}, a key -> slot map, the LRU
// order of ready entries (most recently used at the head; pinned entries leave it), resident bytes, and the state
// machine the backend drives (absent -> queued -> building -> built (-> compacted); building -> queued (retry);
// building -> failed). basic_blas_cache (rtas/blas_cache.hpp) adds what enters and leaves the table: requests by
// mesh or capture, removal by key, mesh or buffer, and eviction by its policy.
//
// Every payload handed back goes to a `retire` callable: retire(payload), or retire(payload, key) when it accepts
// the key. pin(h) keeps an entry out of the eviction walk (it leaves the LRU order) for users that reference its
// BLAS without requesting it each frame, such as retained instances; unpin(h, frame) puts it back as used at
// `frame`. A slot is reserved before anything is committed, and free slots keep their vectors for the next capture,
// so the per-frame path (find / get / touch / pin) and removal are allocation-free. A removed entry's handle is
// stale forever. Errors (stale handle, wrong state, address 0) leave the entry unchanged and never consume a payload.
// The destructor asserts that no payload is left (call clear()). Not thread-safe: one owner thread.
//
// Device table. enable_blas_table() makes the table keep device_table(), a rtas::blas_table (rtas/blas_table.hpp),
// in step: every transition below (commit of a request, failed, built, replaced or compacted, moved, unbuilt,
// removed with its generation bumped) sets its slot's entry, O(1) and allocation-free; the mirror grows when a slot
// is added (allocate first). Off by default: nothing is kept.

#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "rtas/blas_entry.hpp"
#include "rtas/blas_table.hpp"
#include "rtas/config.hpp"
#include "rtas/detail/hash.hpp"
#include "rtas/handle.hpp"
#include "rtas/mesh_capture.hpp"
#include "rtas/result.hpp"

namespace rtas {

// basic_blas_entry_table<Payload>. Payload: the backend's BLAS object; must be move-constructible; owned by the
// table while its entry is ready.
template <class Payload>
class basic_blas_entry_table {
    static_assert(std::is_move_constructible_v<Payload>, "rtas::basic_blas_cache: Payload must be movable");

public:
    using payload_type = Payload;
    using entry_type = blas_entry<Payload>;

    explicit basic_blas_entry_table(std::size_t initial_capacity = 0) {
        slots_.reserve(initial_capacity);
        free_.reserve(initial_capacity);
        map_.reserve(initial_capacity);
    }
    basic_blas_entry_table(const basic_blas_entry_table&) = delete;
    basic_blas_entry_table& operator=(const basic_blas_entry_table&) = delete;
    basic_blas_entry_table(basic_blas_entry_table&&) noexcept = default;
    basic_blas_entry_table& operator=(basic_blas_entry_table&&) noexcept = default;
    ~basic_blas_entry_table() {
        for (const slot& s : slots_) RTAS_ASSERT(!s.live || !s.e.payload, "rtas::blas_cache destroyed holding a "
                                                                           "payload; call clear(retire) first");
    }

    // Handle of the entry under key, or an invalid handle. O(1), allocation-free, no side effects.
    blas_handle find(std::uint64_t key) const noexcept {
        const std::uint32_t i = map_.find(key);
        return i == detail::flat_u64_map::npos ? blas_handle{} : blas_handle{i, slots_[i].generation};
    }
    // Entry of h, or nullptr if h is invalid or stale. O(1). The pointer is valid until the next non-const call.
    const entry_type* get(blas_handle h) const noexcept { return live(h) ? &slots_[h.index].e : nullptr; }
    // Whether h names a live entry.
    bool contains(blas_handle h) const noexcept { return live(h); }
    // Whether h names a live entry that still wants a build (queued) and whose mesh is alive: an entry of a
    // shared_ptr owner that died is never built (its captured addresses may point into freed buffers). The build
    // queue's liveness check, so it drops such jobs.
    bool wants_build(blas_handle h) const noexcept {
        return live(h) && slots_[h.index].e.state == blas_state::queued && !owner_expired(slots_[h.index]);
    }
    // Marks h used by a TLAS of `frame`: pins it until completed_frame >= frame. O(1).
    result<void> touch(blas_handle h, std::uint64_t frame) {
        if (!live(h)) return stale("touch");
        touch_slot(h.index, frame);
        return {};
    }

    // Pins h: the policy never evicts it, whatever its last use, until unpin(h, frame), which puts it back in the
    // LRU order as used at `frame`. Not counted: one unpin releases any number of pins. Removal still removes it.
    // Errors: errc::stale_handle. O(1), allocation-free.
    result<void> pin(blas_handle h) {
        if (!live(h)) return stale("pin");
        slot& sl = slots_[h.index];
        if (sl.pinned) return {};
        lru_unlink(h.index);
        sl.pinned = true;
        return {};
    }
    result<void> unpin(blas_handle h, std::uint64_t frame) {
        if (!live(h)) return stale("unpin");
        slot& sl = slots_[h.index];
        if (!sl.pinned) return {};
        sl.pinned = false;
        lru_push_front(h.index);
        if (frame > sl.e.last_used) sl.e.last_used = frame;
        return {};
    }
    bool pinned(blas_handle h) const noexcept { return live(h) && slots_[h.index].pinned; }

    // ---- device table -------------------------------------------------------------------------------------------
    // Keeps device_table() in step with every entry from now on (see the header comment): fills it with every slot's
    // current entry once (O(slots)), then O(1) per transition. Idempotent. Throws only std::bad_alloc (table
    // unchanged).
    void enable_blas_table() {
        if (mirror_) return;
        blas_table t(static_cast<std::uint32_t>(slots_.capacity()));
        t.reserve(static_cast<std::uint32_t>(slots_.size()));
        for (std::uint32_t i = 0; i < slots_.size(); ++i) t.set(i, table_entry(i));
        mirror_.emplace(std::move(t));
    }
    // The device table's mirror, or nullptr before enable_blas_table().
    blas_table* device_table() noexcept { return mirror_ ? &*mirror_ : nullptr; }
    const blas_table* device_table() const noexcept { return mirror_ ? &*mirror_ : nullptr; }
    // Slot i's entry as the device table holds it: ready {address, generation, ready}, queued or building {0,
    // generation, pending}, failed {0, generation, failed}, free {0, generation, 0}. i < slots.
    blas_table_entry table_entry(std::uint32_t i) const noexcept {
        const slot& sl = slots_[i];
        blas_table_entry t{0, sl.generation, 0};
        if (!sl.live) return t;
        switch (sl.e.state) {
        case blas_state::built:
        case blas_state::compacted:
            t.address = sl.e.device_address;
            t.state = blas_table_ready;
            break;
        case blas_state::queued:
        case blas_state::building: t.state = blas_table_pending; break;
        case blas_state::failed: t.state = blas_table_failed; break;
        case blas_state::absent: break;
        }
        return t;
    }
    // Slots the table has (handle indices are below it).
    std::uint32_t slot_count() const noexcept { return static_cast<std::uint32_t>(slots_.size()); }

    // ---- backend transitions ------------------------------------------------------------------------------------
    // queued -> building (the backend recorded its build).
    result<void> mark_building(blas_handle h) { return transition(h, blas_state::queued, blas_state::building, "mark_building"); }
    // building -> queued (the build failed and the queue retries it).
    result<void> mark_queued(blas_handle h) { return transition(h, blas_state::building, blas_state::queued, "mark_queued"); }
    // building -> failed (the queue gave up). The entry stays (requests answer failed, failed() lists it with
    // `why`) until removed.
    result<void> mark_failed(blas_handle h, error why = {}) {
        if (auto r = transition(h, blas_state::building, blas_state::failed, "mark_failed"); !r) return r;
        slots_[h.index].e.failure = std::move(why);
        return {};
    }

    // queued|building -> built: stores the payload, its device address and its bytes. The build is GPU work of the
    // current frame (the one begin_frame started), so it counts as a use: the entry is pinned until that frame
    // completes. On error (stale handle, wrong state, address 0) payload is NOT consumed: the caller still owns it.
    result<void> mark_built(blas_handle h, Payload&& payload, std::uint64_t device_address, std::uint64_t bytes) {
        if (!live(h)) return stale("mark_built");
        entry_type& e = slots_[h.index].e;
        if (e.state != blas_state::building && e.state != blas_state::queued)
            return make_error(errc::invalid_argument, std::string("mark_built: entry is ") + to_string(e.state));
        if (device_address == 0) return make_error(errc::invalid_argument, "mark_built: device address 0");
        e.payload.emplace(std::move(payload));
        e.device_address = device_address;
        e.bytes = bytes;
        e.state = blas_state::built;
        resident_ += bytes;
        touch_slot(h.index, frame_);
        note(h.index);
        return {};
    }

    // built|compacted -> compacted (or a LOD / rebuild swap): installs the new payload, hands the old one to
    // retire; counts as a use in the current frame (the copy). On error the new payload is NOT consumed.
    template <class Retire>
    result<void> replace_payload(blas_handle h, Payload&& payload, std::uint64_t device_address, std::uint64_t bytes,
                                 Retire&& retire) {
        if (!live(h)) return stale("replace_payload");
        entry_type& e = slots_[h.index].e;
        if (!is_ready(e.state))
            return make_error(errc::not_ready, std::string("replace_payload: entry is ") + to_string(e.state));
        if (device_address == 0) return make_error(errc::invalid_argument, "replace_payload: device address 0");
        Payload old = std::move(*e.payload);
        e.payload.emplace(std::move(payload));
        resident_ = resident_ - e.bytes + bytes;
        e.bytes = bytes;
        e.device_address = device_address;
        e.state = blas_state::compacted;
        touch_slot(h.index, frame_);
        note(h.index);
        call_retire(retire, std::move(old), e.key);
        return {};
    }

    // The payload of a ready entry, for the backend to update in place (a refit's counters, a compaction swapped
    // into it). The device address and bytes the cache reports are changed only through mark_compacted or
    // set_address. nullptr when h is stale or the entry is not ready.
    Payload* payload(blas_handle h) noexcept {
        if (!live(h)) return nullptr;
        entry_type& e = slots_[h.index].e;
        return is_ready(e.state) && e.payload ? &*e.payload : nullptr;
    }

    // built|compacted -> queued: the commands that wrote the payload will never run (the engine dropped
    // the frame's command buffer). The payload goes to retire, resident bytes drop, and the entry waits for a new
    // build (push it to the build queue again). Errors (stale handle, entry not ready) leave it unchanged.
    template <class Retire>
    result<void> mark_unbuilt(blas_handle h, Retire&& retire) {
        if (!live(h)) return stale("mark_unbuilt");
        entry_type& e = slots_[h.index].e;
        if (!is_ready(e.state))
            return make_error(errc::invalid_argument, std::string("mark_unbuilt: entry is ") + to_string(e.state));
        resident_ -= e.bytes;
        e.bytes = 0;
        e.device_address = 0;
        e.state = blas_state::queued;
        note(h.index);
        if (e.payload) {
            Payload p = std::move(*e.payload);
            e.payload.reset();
            call_retire(retire, std::move(p), e.key);
        }
        return {};
    }

    // built -> compacted, after the backend swapped the compacted structure into payload(h) in place
    // (and retired the original itself). Counts as a use in the current frame (the copy).
    result<void> mark_compacted(blas_handle h, std::uint64_t device_address, std::uint64_t bytes) {
        if (!live(h)) return stale("mark_compacted");
        entry_type& e = slots_[h.index].e;
        if (e.state != blas_state::built)
            return make_error(errc::invalid_argument, std::string("mark_compacted: entry is ") + to_string(e.state));
        if (auto r = set_address(h, device_address, bytes); !r) return r;
        e.state = blas_state::compacted;
        return {};
    }

    // A ready entry's structure moved (an in-place rebuild into new storage): new address and bytes. Counts as a
    // use in the current frame. State unchanged.
    result<void> set_address(blas_handle h, std::uint64_t device_address, std::uint64_t bytes) {
        if (!live(h)) return stale("set_address");
        entry_type& e = slots_[h.index].e;
        if (!is_ready(e.state))
            return make_error(errc::not_ready, std::string("set_address: entry is ") + to_string(e.state));
        if (device_address == 0) return make_error(errc::invalid_argument, "set_address: device address 0");
        resident_ = resident_ - e.bytes + bytes;
        e.bytes = bytes;
        e.device_address = device_address;
        touch_slot(h.index, frame_);
        note(h.index);
        return {};
    }

    // ---- observers ----------------------------------------------------------------------------------------------
    std::size_t size() const noexcept { return map_.size(); }
    bool empty() const noexcept { return map_.empty(); }
    // Sum of bytes of ready entries.
    std::uint64_t resident_bytes() const noexcept { return resident_; }
    // The frame the cache's begin_frame started, and the newest frame known complete then.
    std::uint64_t frame() const noexcept { return frame_; }
    std::uint64_t completed_frame() const noexcept { return completed_; }
    // Every entry in state failed, with its error. O(entries); allocates the answer.
    std::vector<failed_mesh> failed() const {
        std::vector<failed_mesh> out;
        for (std::uint32_t i = 0; i < slots_.size(); ++i) {
            const slot& sl = slots_[i];
            if (sl.live && sl.e.state == blas_state::failed)
                out.push_back({blas_handle{i, sl.generation}, sl.e.key, sl.e.by_pointer, sl.e.failure});
        }
        return out;
    }
    // Calls f(blas_handle, const entry_type&) for every live entry (order unspecified). f must not modify the cache.
    template <class F>
    void for_each(F&& f) const {
        for (std::uint32_t i = 0; i < slots_.size(); ++i)
            if (slots_[i].live) f(blas_handle{i, slots_[i].generation}, slots_[i].e);
    }


protected:
    static constexpr std::uint32_t npos = 0xFFFFFFFFu;

    struct slot {
        entry_type e;
        std::weak_ptr<const void> owner; // pointer route only
        std::uint32_t generation = 0;
        std::uint32_t older = npos;      // LRU list: towards the tail (least recently used)
        std::uint32_t newer = npos;
        bool live = false;
        bool pinned = false;             // outside the LRU list (pin)
    };

    static bool owner_expired(const slot& s) noexcept { return s.e.by_pointer && s.owner.expired(); }

    template <class Owner>
    static bool same_owner(const std::weak_ptr<const void>& a, const Owner& b) noexcept {
        return !a.owner_before(b) && !b.owner_before(a);
    }

    bool live(blas_handle h) const noexcept { return detail::names_live_slot(slots_, h); }
    static error stale(const char* what) { return make_error(errc::stale_handle, std::string(what) + ": stale handle"); }

    result<void> transition(blas_handle h, blas_state from, blas_state to, const char* what) {
        if (!live(h)) return stale(what);
        entry_type& e = slots_[h.index].e;
        if (e.state != from)
            return make_error(errc::invalid_argument,
                              std::string(what) + ": entry is " + to_string(e.state) + ", expected " + to_string(from));
        e.state = to;
        note(h.index);
        return {};
    }

    // Slot i's entry changed: the device table's mirror follows. O(1), allocation-free.
    void note(std::uint32_t i) noexcept {
        if (mirror_) mirror_->set(i, table_entry(i));
    }

    blas_lookup answer(std::uint32_t i, bool queued_now) const noexcept {
        const entry_type& e = slots_[i].e;
        return {blas_handle{i, slots_[i].generation}, e.state, is_ready(e.state) ? e.device_address : 0, queued_now,
                e.triangle_estimate, e.byte_estimate};
    }

    // Turns the reserved free slot i (reserve_slot) into the entry of c. Everything that may allocate happens
    // before the entry is committed: a bad_alloc leaves the slot free and the cache as it was.
    result<blas_lookup> commit(std::uint32_t i, captured_mesh&& c, std::uint64_t frame) {
        map_.reserve(map_.size() + 1);
        // Commit: nothing below allocates.
        free_.pop_back();
        slot& sl = slots_[i];
        entry_type& e = sl.e;
        e.key = c.key;
        e.state = blas_state::queued;
        e.surfaces = std::move(c.surfaces);
        e.buffers = std::move(c.buffers);
        e.triangle_estimate = c.triangle_estimate;
        e.byte_estimate = c.byte_estimate;
        e.bytes = 0;
        e.payload.reset();
        e.device_address = 0;
        e.last_used = frame;
        e.deformable = c.deformable;
        e.by_pointer = c.by_pointer;
        e.type = c.type;
        e.geometry_hash = c.geometry_hash;
        e.debug_name = std::move(c.debug_name);
        e.failure = error{};
        sl.owner = std::move(c.owner);
        if (e.by_pointer) ++owned_;
        sl.live = true;
        map_.insert_or_assign(e.key, i);
        lru_push_front(i);
        note(i);
        return answer(i, true);
    }

    // The slot the next entry takes: the back of free_, left there until the entry is committed. A new slot is
    // added to free_ first; free_ keeps capacity for every slot, so remove_slot never allocates.
    std::uint32_t reserve_slot() {
        if (free_.empty()) {
            RTAS_ASSERT(slots_.size() < npos, "rtas::blas_cache: too many entries");
            free_.reserve(slots_.size() + 1);
            if (mirror_) mirror_->reserve(static_cast<std::uint32_t>(slots_.size() + 1));
            slots_.emplace_back();
            free_.push_back(static_cast<std::uint32_t>(slots_.size() - 1));
        }
        return free_.back();
    }

    template <class Retire>
    void remove_slot(std::uint32_t i, Retire& retire) {
        slot& sl = slots_[i];
        RTAS_ASSERT(sl.live, "removing a dead slot");
        entry_type& e = sl.e;
        map_.erase(e.key);
        lru_unlink(i);
        if (is_ready(e.state)) resident_ -= e.bytes;
        sl.live = false;
        sl.pinned = false;
        // Every handle to it is stale from now on; a slot whose generations are used up is retired (not freed).
        const bool reusable = detail::advance_generation(sl.generation);
        if (e.by_pointer) --owned_;
        sl.owner.reset();
        e.state = blas_state::absent;
        e.surfaces.clear();
        e.buffers.clear();
        e.device_address = 0;
        e.bytes = 0;
        note(i); // free, with the bumped generation
        if (e.payload) {
            Payload p = std::move(*e.payload);
            e.payload.reset();
            if (reusable) free_.push_back(i);
            call_retire(retire, std::move(p), e.key);
        } else if (reusable) {
            free_.push_back(i);
        }
    }

    // retire(payload, key) when the callable takes the key, else retire(payload).
    template <class Retire>
    static void call_retire(Retire& retire, Payload&& p, std::uint64_t key) {
        if constexpr (std::is_invocable_v<Retire&, Payload&&, std::uint64_t>) retire(std::move(p), key);
        else retire(std::move(p));
    }

    void touch_slot(std::uint32_t i, std::uint64_t frame) {
        entry_type& e = slots_[i].e;
        if (frame > e.last_used) e.last_used = frame;
        if (slots_[i].pinned) return; // outside the LRU order until unpinned
        if (lru_head_ != i) {
            lru_unlink(i);
            lru_push_front(i);
        }
    }
    void lru_push_front(std::uint32_t i) {
        slots_[i].older = lru_head_;
        slots_[i].newer = npos;
        if (lru_head_ != npos) slots_[lru_head_].newer = i;
        lru_head_ = i;
        if (lru_tail_ == npos) lru_tail_ = i;
    }
    void lru_unlink(std::uint32_t i) {
        slot& s = slots_[i];
        if (s.older != npos) slots_[s.older].newer = s.newer;
        else if (lru_tail_ == i) lru_tail_ = s.newer;
        if (s.newer != npos) slots_[s.newer].older = s.older;
        else if (lru_head_ == i) lru_head_ = s.older;
        s.older = s.newer = npos;
    }

    std::vector<slot> slots_;
    std::vector<std::uint32_t> free_;
    detail::flat_u64_map map_;
    std::uint32_t lru_head_ = npos; // most recently used
    std::uint32_t lru_tail_ = npos; // least recently used
    std::uint64_t resident_ = 0;
    std::size_t owned_ = 0; // live entries identified by shared_ptr owner
    std::uint64_t frame_ = 0;
    std::uint64_t completed_ = 0;
    std::optional<blas_table> mirror_; // enable_blas_table()
};

} // namespace rtas

#endif // RTAS_BLAS_ENTRY_TABLE_HPP
