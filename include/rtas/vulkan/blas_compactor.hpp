#ifndef RTAS_VULKAN_BLAS_COMPACTOR_HPP
#define RTAS_VULKAN_BLAS_COMPACTOR_HPP

// The whole BLAS compaction lifecycle, without a host wait:
//
//   query slots          one VkQueryPool (ACCELERATION_STRUCTURE_COMPACTED_SIZE) made at create(); a build with
//                        allow_compaction takes a slot (acquire_slot), its batch resets it before the build and
//                        writes the compacted size after it (record_reset, record_size_query)
//   record_compactions   once per frame: reads the sizes of builds whose frame has completed with
//                        vkGetQueryPoolResults without the WAIT bit (VK_NOT_READY: next frame), and for those worth
//                        it records a MODE_COMPACT copy into a new, smaller structure that replaces the object's,
//                        retiring the original into the engine's garbage_ring
//   release_slot         a slot goes back when its compaction is recorded or skipped, or its object is retired
//
// A recycled slot is never read before its reset ran: a slot is read only for an object whose build frame (the
// frame of the reset too) has completed. The compactor is owned by basic_blas_builder, which forwards to it; it
// never submits, waits or destroys anything the GPU may still use. Not thread-safe: one recording thread.

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/detail/owned_state.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/acceleration_structure.hpp"
#include "rtas/vulkan/allocator.hpp"
#include "rtas/vulkan/blas_types.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk {

template <allocator Allocator>
class basic_blas_compactor {
public:
    // Reads compaction_query_capacity, max_compactions_per_frame and min_compaction_saving of `info` and creates
    // the query pool (none when the capacity is 0: every build then gets compaction_query = -1). `d` and `alloc`
    // must outlive the compactor (pointers are kept).
    static result<basic_blas_compactor> create(const dispatch& d, Allocator& alloc, const blas_builder_create_info& info) {
        basic_blas_compactor c;
        c.s_->d = &d;
        c.s_->alloc = &alloc;
        c.s_->capacity = info.compaction_query_capacity;
        c.s_->max_per_frame = info.max_compactions_per_frame;
        c.s_->min_saving = info.min_compaction_saving;
        if (info.compaction_query_capacity > 0) {
            auto qci = make_info<VkQueryPoolCreateInfo>(VK_STRUCTURE_TYPE_QUERY_POOL_CREATE_INFO);
            qci.queryType = VK_QUERY_TYPE_ACCELERATION_STRUCTURE_COMPACTED_SIZE_KHR;
            qci.queryCount = info.compaction_query_capacity;
            if (VkResult r = d.CreateQueryPool(d.device, &qci, d.allocation_callbacks, &c.s_->pool); r != VK_SUCCESS)
                return make_vk_error(r, "blas_builder::create: vkCreateQueryPool failed");
            c.s_->free_slots.reserve(info.compaction_query_capacity);
            for (std::uint32_t s = info.compaction_query_capacity; s-- > 0;)
                c.s_->free_slots.push_back(static_cast<std::int32_t>(s));
        }
        return c;
    }

    // Move-only (noexcept moves: the state moves whole, rtas/detail/owned_state.hpp). Destruction and move
    // assignment destroy the query pool held at once: the device must no longer use it.
    basic_blas_compactor() = default;

    // A free query slot for a new build's compacted-size query, or -1 when none is free (every slot in use, or no
    // pool); each -1 is counted in stats().queries_exhausted.
    std::int32_t acquire_slot() noexcept {
        if (s_->free_slots.empty()) {
            ++s_->stats.queries_exhausted;
            return -1;
        }
        const std::int32_t slot = s_->free_slots.back();
        s_->free_slots.pop_back();
        return slot;
    }
    // Gives obj's slot back (if it holds one) and clears obj.compaction_query. Never allocates: the free list has
    // room for every slot.
    void release_slot(blas_object& obj) noexcept {
        if (obj.compaction_query >= 0 && s_->pool != VK_NULL_HANDLE && s_->free_slots.size() < s_->free_slots.capacity())
            s_->free_slots.push_back(obj.compaction_query);
        obj.compaction_query = -1;
    }

    // Before the build that writes obj's query: vkCmdResetQueryPool of its slot. Nothing when it holds none.
    void record_reset(VkCommandBuffer cmd, const blas_object& obj) const {
        if (obj.compaction_query >= 0)
            s_->d->CmdResetQueryPool(cmd, s_->pool, static_cast<std::uint32_t>(obj.compaction_query), 1);
    }
    // After the build and its AS write -> AS read barrier: the compacted-size query of obj into its slot.
    void record_size_query(VkCommandBuffer cmd, const blas_object& obj) const {
        if (obj.compaction_query >= 0)
            s_->d->CmdWriteAccelerationStructuresPropertiesKHR(cmd, 1, &obj.handle,
                                                              VK_QUERY_TYPE_ACCELERATION_STRUCTURE_COMPACTED_SIZE_KHR,
                                                              s_->pool, static_cast<std::uint32_t>(obj.compaction_query));
    }

    // Non-blocking compaction, once per frame. For each object with a pending query (compaction_query >= 0) whose
    // build frame has completed (built_frame <= completed), reads the compacted size with vkGetQueryPoolResults
    // (VK_QUERY_RESULT_64_BIT, no WAIT: VK_NOT_READY leaves it for the next frame); if it saves at least
    // min_compaction_saving, records vkCmdCopyAccelerationStructureKHR(MODE_COMPACT) into a new structure, swaps
    // it into *objects[i] and retires the original into `ring` at `frame` (the copy reads it in this frame; TLAS
    // of earlier frames reference it). At most max_compactions_per_frame copies; one barrier (AS write -> AS read)
    // after the copies. Null pointers and objects without a pending query are ignored.
    template <garbage_ring Ring>
    blas_compaction_report record_compactions(VkCommandBuffer cmd, std::span<blas_object* const> objects,
                                              std::uint64_t frame, std::uint64_t completed, Ring& ring) {
        RTAS_ASSERT(s_->d != nullptr, "blas_compactor used before create()");
        blas_compaction_report rep;
        for (std::size_t i = 0; i < objects.size(); ++i) {
            blas_object* const p = objects[i];
            if (p == nullptr || !*p || p->compaction_query < 0) continue;
            blas_object& obj = *p;
            if (obj.built_frame > completed) {
                ++rep.not_ready;
                continue;
            }
            if (rep.recorded >= s_->max_per_frame) {
                ++rep.deferred;
                continue;
            }
            std::uint64_t size = 0;
            const VkResult qr = read_size(obj, size);
            if (qr == VK_NOT_READY) {
                ++rep.not_ready;
                continue;
            }
            if (qr != VK_SUCCESS) {
                fail(rep, i, make_vk_error(qr, "blas_builder::record_compactions: vkGetQueryPoolResults failed"));
                give_up_unless_transient(obj, rep.last_error);
                continue;
            }
            if (size != 0 && size <= obj.size) {
                ++rep.queried;
                rep.queried_bytes_before += obj.size;
                rep.queried_bytes_after += size;
            }
            if (size == 0 || size > obj.size || obj.size - size < s_->min_saving) {
                release_slot(obj);
                ++rep.skipped;
                continue;
            }
            const VkDeviceSize before = obj.size;
            if (auto c = record_copy(cmd, obj, size, frame, ring); !c) {
                fail(rep, i, std::move(c).error());
                give_up_unless_transient(obj, rep.last_error);
                continue;
            }
            rep.bytes_before += before;
            rep.bytes_after += obj.size;
            ++rep.recorded;
        }
        if (rep.recorded > 0) {
            detail::record_blas_write_barrier(*s_->d, cmd);
            s_->stats.compactions += rep.recorded;
            s_->stats.bytes_saved += rep.bytes_saved();
        }
        return rep;
    }

    VkQueryPool query_pool() const noexcept { return s_->pool; }

    blas_compactor_stats stats() const noexcept {
        blas_compactor_stats st = s_->stats;
        st.queries_in_use = s_->pool == VK_NULL_HANDLE ? 0 : s_->capacity - static_cast<std::uint32_t>(s_->free_slots.size());
        return st;
    }

private:
    VkResult read_size(const blas_object& obj, std::uint64_t& size) const {
        const dispatch& d = *s_->d;
        return d.GetQueryPoolResults(d.device, s_->pool, static_cast<std::uint32_t>(obj.compaction_query), 1,
                                     sizeof(size), &size, sizeof(size), VK_QUERY_RESULT_64_BIT);
    }

    // A new structure of `size` bytes (named obj.name), the MODE_COMPACT copy into it, the original retired; obj takes the new one.
    // On failure nothing is recorded and obj (with its query slot) is unchanged.
    template <class Ring>
    result<void> record_copy(VkCommandBuffer cmd, blas_object& obj, VkDeviceSize size, std::uint64_t frame, Ring& ring) {
        const dispatch& d = *s_->d;
        auto c = detail::create_structure(d, *s_->alloc, size, VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR,
                                          "blas compaction", obj.name);
        if (!c) return std::move(c).error();
        auto ci = make_info<VkCopyAccelerationStructureInfoKHR>(VK_STRUCTURE_TYPE_COPY_ACCELERATION_STRUCTURE_INFO_KHR);
        ci.src = obj.handle;
        ci.dst = c->handle;
        ci.mode = VK_COPY_ACCELERATION_STRUCTURE_MODE_COMPACT_KHR;
        d.CmdCopyAccelerationStructureKHR(cmd, &ci);
        release_slot(obj);
        detail::retire_to(ring, garbage{obj.handle, obj.storage, VK_NULL_HANDLE}, frame);
        obj.handle = c->handle;
        obj.address = c->address;
        obj.storage = c->storage;
        obj.size = c->size;
        obj.compacted = true;
        obj.built_frame = frame;
        return {};
    }

    // Out of memory passes: the object keeps its query slot and is tried again next frame. Any other failure (a
    // lost device, a driver error) would fail again every frame: the object stays uncompacted (valid as built).
    void give_up_unless_transient(blas_object& obj, const rtas::error& e) noexcept {
        if (failure_kind_of(e.code) != failure_kind::transient) {
            release_slot(obj);
            ++s_->stats.given_up;
        }
    }

    static void fail(blas_compaction_report& rep, std::size_t index, rtas::error e) {
        ++rep.failed;
        rep.last_error = std::move(e);
        rep.last_error_object = index;
    }

    // Everything the compactor owns, in one value so that a move takes all of it.
    struct state {
        const dispatch* d = nullptr;
        Allocator* alloc = nullptr;
        std::uint32_t capacity = 0;
        std::uint32_t max_per_frame = 0;
        VkDeviceSize min_saving = 0;
        VkQueryPool pool = VK_NULL_HANDLE;
        std::vector<std::int32_t> free_slots; // capacity() == capacity: release_slot never allocates
        blas_compactor_stats stats{};
    };
    rtas::detail::owned_state<state, detail::release_query_pool> s_;
};

} // namespace rtas::vk

#endif // RTAS_VULKAN_BLAS_COMPACTOR_HPP
