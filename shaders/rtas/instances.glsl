// rtas GPU-written instances: the engine's own compute shader turns BLAS handles into TLAS instance records through
// rtas's device BLAS table, so a handle whose BLAS was removed, evicted, replaced or never built can never put a
// dangling address into a TLAS.
//
// The host side is rtas::vk::basic_device_instances (rtas/vulkan/device_instances.hpp), or the manager's
// record_blas_table / device_instance_buffer / build_tlas_device. Per frame the host hands the shader an
// rtas_frame_view (push constant or uniform: 40 bytes, std430/scalar-compatible layout below) and the shader calls
//   rtas_make_instance(view, handle, row0, row1, row2, custom_index, mask, sbt_offset, flags)   per instance
//   rtas_store_instance(instances_address, i, record)                                           into slot i
// and, for every slot past its real count up to the count given to build_tlas_device,
//   rtas_store_instance(instances_address, i, rtas_unhittable_instance(view)).
// Handles are rtas::blas_handle {index, generation} as uvec2(index, generation) (rtas::vk::manager::request(mesh)).
//
// What the shader may assume:
//   - The table is exact for the frame whose view it got: an entry READY in it names a BLAS that exists, is built,
//     and stays alive until that frame has completed on the GPU, so it is safe for THIS frame's TLAS build.
//   - A handle of a slot freed in this frame or earlier (removed, evicted, owner died) resolves as stale, never as
//     the slot's next occupant (the generation is compared); an index past table_capacity is stale too.
//   - rtas_resolve and rtas_make_instance stay in bounds of the table, the request list and the bitmap, whatever the
//     handle (an entry never written is a free one: stale). rtas_store_instance writes record i unchecked: i below
//     the capacity of the buffer it was given is the caller's to keep.
//   - rtas_unhittable_instance is never hit by any ray (mask 0, zero 3x4) and references the hole BLAS, so an
//     update may turn it into a live instance and back (it is degenerate, not inactive: VUID-
//     vkCmdBuildAccelerationStructuresKHR-pInfos-03663 / -03664).
// What it must not assume:
//   - That an address stays valid in a later frame: resolve every frame, never cache addresses (or records) across
//     frames; a BLAS may be compacted (new address), evicted or removed between two frames.
//   - That a view is valid for another frame: use only the view answered for the frame being recorded.
//   - That the request list holds every request: request_count counts them all, but only the first
//     request_capacity are stored (request_count > request_capacity: the host reports the list as overflowed).
//   - Any order of the counters or the request list between invocations (atomics).
//   - That the custom index or SBT offset are checked: pass values below 2^24, mask and flags below 2^8.
//
// Requires #version 460 (or 450 with the extensions below), the device feature bufferDeviceAddress (rtas requires
// it) and the extensions this file enables: GL_EXT_buffer_reference, GL_EXT_buffer_reference_uvec2.
#ifndef RTAS_INSTANCES_GLSL
#define RTAS_INSTANCES_GLSL

#extension GL_EXT_buffer_reference : require
#extension GL_EXT_buffer_reference_uvec2 : require

// State bits of an rtas_blas_entry (rtas::blas_table_ready, _pending, _failed).
const uint RTAS_BLAS_READY = 1u;
const uint RTAS_BLAS_PENDING = 2u;
const uint RTAS_BLAS_FAILED = 4u;

// One entry per BLAS-cache slot, indexed by blas_handle.index (rtas::blas_table_entry). 16 bytes.
struct rtas_blas_entry {
    uvec2 address;   // BLAS device address (lo, hi) when READY, else 0
    uint generation; // the slot's current generation: a handle is live exactly when its generation matches
    uint state;      // RTAS_BLAS_READY / _PENDING / _FAILED; 0: a free slot
};

// What the host answers for one frame (rtas::vk::device_frame_view). 40 bytes.
struct rtas_frame_view {
    uvec2 table;           // device address of rtas_blas_entry[table_capacity]
    uvec2 feedback;        // device address of this frame's feedback (counters, request list, dedup bitmap)
    uvec2 hole;            // address of rtas's empty hole BLAS: what unhittable instances reference
    uint table_capacity;   // entries in the table (a handle index >= this is stale)
    uint request_capacity; // request list entries
    uint frame_lo;         // low 32 bits of the frame number
    uint pad;
};

// = VkAccelerationStructureInstanceKHR, 64 bytes: rows of the 3x4 row-major transform, custom index (24 bits) |
// mask << 24, SBT record offset (24 bits) | flags << 24, the BLAS device address (lo, hi).
struct rtas_instance {
    vec4 row0;
    vec4 row1;
    vec4 row2;
    uint custom_index_and_mask;
    uint sbt_offset_and_flags;
    uvec2 reference;
};

layout(buffer_reference, std430, buffer_reference_align = 16) readonly buffer rtas_table_ref {
    rtas_blas_entry entries[];
};
// The frame's feedback: counters, then request_capacity requests (uvec2(index, generation) each), then the dedup
// bitmap of (table_capacity + 31) / 32 words (rtas_feedback_bits_ref at feedback + 16 + 8 * request_capacity).
layout(buffer_reference, std430, buffer_reference_align = 8) buffer rtas_feedback_ref {
    uint not_ready;     // resolves of a live handle whose BLAS is PENDING
    uint stale;         // resolves of a handle whose generation does not match, of a free slot, or out of range
    uint failed;        // resolves of a live handle whose BLAS FAILED
    uint request_count; // requests appended (> request_capacity: the list overflowed)
    uvec2 requests[];   // request_capacity entries: each PENDING handle at most once per frame
};
layout(buffer_reference, std430, buffer_reference_align = 4) buffer rtas_feedback_bits_ref {
    uint bits[];
};
layout(buffer_reference, std430, buffer_reference_align = 16) writeonly buffer rtas_instances_ref {
    rtas_instance records[];
};

// Looks up `handle` (x = index, y = generation). Answers true and the BLAS address when READY; otherwise counts it
// (not_ready / stale / failed) in the frame's feedback and, when PENDING, appends it to the request list once per
// frame (deduplicated through the bitmap). Never reads or writes out of bounds.
bool rtas_resolve(rtas_frame_view view, uvec2 handle, out uvec2 address) {
    address = uvec2(0u);
    rtas_feedback_ref fb = rtas_feedback_ref(view.feedback);
    if (handle.x >= view.table_capacity) {
        atomicAdd(fb.stale, 1u);
        return false;
    }
    rtas_blas_entry e = rtas_table_ref(view.table).entries[handle.x];
    if (e.generation != handle.y || e.state == 0u) {
        atomicAdd(fb.stale, 1u);
        return false;
    }
    if ((e.state & RTAS_BLAS_READY) != 0u) {
        address = e.address;
        return true;
    }
    if ((e.state & RTAS_BLAS_FAILED) != 0u) {
        atomicAdd(fb.failed, 1u);
        return false;
    }
    atomicAdd(fb.not_ready, 1u);
    // First request of this index in the frame: append it (the count grows past the capacity on overflow).
    // The bitmap follows the request list: feedback + 16 + 8 * request_capacity (a 64-bit add, with carry).
    uint carry;
    uint bits_lo = uaddCarry(view.feedback.x, 16u + 8u * view.request_capacity, carry);
    rtas_feedback_bits_ref bits = rtas_feedback_bits_ref(uvec2(bits_lo, view.feedback.y + carry));
    uint bit = 1u << (handle.x & 31u);
    if ((atomicOr(bits.bits[handle.x >> 5], bit) & bit) == 0u) {
        uint slot = atomicAdd(fb.request_count, 1u);
        if (slot < view.request_capacity) fb.requests[slot] = handle;
    }
    return false;
}

// The instance no ray ever hits: mask 0, zero 3x4, the hole BLAS (an update may switch it to a live one and back).
rtas_instance rtas_unhittable_instance(rtas_frame_view view) {
    rtas_instance inst;
    inst.row0 = vec4(0.0);
    inst.row1 = vec4(0.0);
    inst.row2 = vec4(0.0);
    inst.custom_index_and_mask = 0u;
    inst.sbt_offset_and_flags = 0u;
    inst.reference = view.hole;
    return inst;
}

// The record of `handle`: with a READY handle, the given fields (custom_index < 2^24, mask, sbt_offset < 2^24, flags
// as VkGeometryInstanceFlagsKHR) and rows = the 3x4 row-major transform; otherwise (counted in the feedback)
// rtas_unhittable_instance.
rtas_instance rtas_make_instance(rtas_frame_view view, uvec2 handle, vec4 row0, vec4 row1, vec4 row2, uint custom_index,
                                 uint mask, uint sbt_offset, uint flags) {
    uvec2 address;
    if (!rtas_resolve(view, handle, address)) return rtas_unhittable_instance(view);
    rtas_instance inst;
    inst.row0 = row0;
    inst.row1 = row1;
    inst.row2 = row2;
    inst.custom_index_and_mask = (custom_index & 0xFFFFFFu) | ((mask & 0xFFu) << 24);
    inst.sbt_offset_and_flags = (sbt_offset & 0xFFFFFFu) | ((flags & 0xFFu) << 24);
    inst.reference = address;
    return inst;
}

// Writes `inst` as record i of the instance buffer at `instances_address` (16-byte aligned: rtas's buffer is).
void rtas_store_instance(uvec2 instances_address, uint i, rtas_instance inst) {
    rtas_instances_ref(instances_address).records[i] = inst;
}

#endif // RTAS_INSTANCES_GLSL
