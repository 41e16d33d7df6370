#ifndef RTAS_VULKAN_TLAS_SLOTS_HPP
#define RTAS_VULKAN_TLAS_SLOTS_HPP

// The TLAS builder's per-frame structures: one TLAS per frame in flight (frame slot i writes TLAS i only, never
// the one an earlier frame's shaders may still read), each in its own acceleration-structure storage range, named
// "rtas tlas slot <i>" when debug names are on. Storage grows geometrically and never shrinks; the reuse test
// compares the size a build needs with the size the structure was created with, never the allocation's rounded
// size. A grown-out TLAS goes to the caller's retire sink with the frame after whose completion nothing reads it.
//
// Each slot also remembers the frame that prepared its instances (instances()) and the frame that last recorded
// into it (record()), so the builder's observers can find "frame's TLAS".
//
// A part of both TLAS paths (rtas/vulkan/tlas_record.hpp's tlas_resources): plain data (moved by copying its members and resetting the source), freed only by
// release(). The dispatch table and allocator it was created with must outlive it. Not thread-safe.

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/frame.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/acceleration_structure.hpp"
#include "rtas/vulkan/debug_names.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/instance_ring.hpp"
#include "rtas/vulkan/memory.hpp"

namespace rtas::vk {

struct tlas_slot {
    detail::created_structure tlas{}; // handle, address, storage, created size
    std::uint64_t prepared_frame = 0;  // the frame instances() prepared (while prepared)
    std::uint64_t recorded_frame = 0;  // the last frame record() built into this slot
    std::uint32_t prepared_count = 0;
    bool prepared = false;
};

template <allocator Allocator>
class basic_tlas_slots {
public:
    basic_tlas_slots() = default;

    // `count` slots, each with a TLAS of `size` bytes, named "<name> <i>". Errors: allocator or driver errors;
    // nothing is left.
    static result<basic_tlas_slots> create(const dispatch& d, Allocator& alloc, std::uint32_t count, VkDeviceSize size,
                                           const char* name = "rtas tlas slot") {
        basic_tlas_slots s;
        s.d_ = &d;
        s.alloc_ = &alloc;
        s.name_ = name;
        s.slots_.resize(count);
        for (std::uint32_t i = 0; i < count; ++i) {
            auto t = s.create_tlas(size, i);
            if (!t) {
                s.release();
                return std::move(t).error();
            }
            s.slots_[i].tlas = *t;
        }
        return s;
    }

    // A TLAS for slot i of at least `needed` bytes (current created size x factor^k), not yet installed: install()
    // it once everything else of the build succeeded, or drop() it.
    result<detail::created_structure> allocate_grown(std::uint32_t i, VkDeviceSize needed, std::uint32_t factor) {
        return create_tlas(detail::grown(slots_[i].tlas.size, needed, factor), i);
    }
    // Installs `fresh` in slot i; the old TLAS goes to `sink` with `frame`.
    template <garbage_ring Sink>
    void install(std::uint32_t i, const detail::created_structure& fresh, Sink& sink, std::uint64_t frame) {
        detail::created_structure& old = slots_[i].tlas;
        detail::retire_to(sink, garbage{old.handle, old.storage, VK_NULL_HANDLE}, frame);
        old = fresh;
    }
    void drop(detail::created_structure& t) {
        destroy(t);
        t = {};
    }

    // The slot `frame` recorded into or prepared, else its unchecked slot frame % size().
    std::uint32_t slot_of(std::uint64_t frame) const noexcept {
        for (std::uint32_t i = 0; i < slots_.size(); ++i)
            if (frame != 0 && (slots_[i].recorded_frame == frame || (slots_[i].prepared && slots_[i].prepared_frame == frame)))
                return i;
        return unchecked_slot(frame, static_cast<std::uint32_t>(slots_.size())).index;
    }

    tlas_slot& operator[](std::uint32_t i) noexcept { return slots_[i]; }
    const tlas_slot& operator[](std::uint32_t i) const noexcept { return slots_[i]; }
    std::uint32_t size() const noexcept { return static_cast<std::uint32_t>(slots_.size()); }
    bool empty() const noexcept { return slots_.empty(); }
    auto begin() noexcept { return slots_.begin(); }
    auto end() noexcept { return slots_.end(); }
    auto begin() const noexcept { return slots_.begin(); }
    auto end() const noexcept { return slots_.end(); }

    // Destroys every TLAS at once (the GPU no longer reads any). Idempotent.
    void release() {
        for (auto& sl : slots_) destroy(sl.tlas);
        slots_.clear();
    }

private:
    result<detail::created_structure> create_tlas(VkDeviceSize size, std::uint32_t i) {
        auto c = detail::create_structure(*d_, *alloc_, size, VK_ACCELERATION_STRUCTURE_TYPE_TOP_LEVEL_KHR,
                                          "tlas_builder");
        if (!c) return std::move(c).error();
        detail::set_object_name(*d_, VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR, detail::object_handle(c->handle),
                                std::string(name_) + " " + std::to_string(i));
        return c;
    }
    void destroy(const detail::created_structure& t) {
        if (t.handle != VK_NULL_HANDLE) d_->DestroyAccelerationStructureKHR(d_->device, t.handle, d_->allocation_callbacks);
        if (t.storage) alloc_->free(t.storage);
    }

    const dispatch* d_ = nullptr;
    Allocator* alloc_ = nullptr;
    const char* name_ = "rtas tlas slot"; // a string literal
    std::vector<tlas_slot> slots_;
};

} // namespace rtas::vk

#endif // RTAS_VULKAN_TLAS_SLOTS_HPP
