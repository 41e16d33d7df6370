#ifndef RTAS_RESULT_HPP
#define RTAS_RESULT_HPP

// Errors. Bad input and driver failures come back as rtas::error (code, VkResult, message); misuse of the API is
// caught by RTAS_ASSERT. rtas itself never throws. Host allocations go through the standard library, so
// std::bad_alloc propagates out of calls that allocate (or aborts, under -fno-exceptions); state stays consistent
// (the call did nothing), and the functions declared noexcept never allocate.

#include <cstdint>
#include <string>
#include <system_error>
#include <type_traits>
#include <utility>
#include <variant>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"

namespace rtas {

enum class errc : int {
    ok = 0,
    invalid_argument,     // a parameter is out of its documented range
    non_finite_transform, // a transform holds NaN or infinity
    out_of_range,         // a field does not fit its bit width (custom index 24 bits, SBT offset 24 bits, ...)
    capacity_exceeded,    // more items than the caller's buffer or a device limit holds
    not_found,            // no entry for that key or handle
    stale_handle,         // the handle's entry was removed or reused
    not_ready,            // the BLAS is queued or building; skip it this frame
    missing_extension,    // the device lacks a required extension
    missing_feature,      // the device lacks a required feature
    unsupported,          // the request is legal Vulkan but this device or configuration cannot do it
    update_not_allowed,   // an update (refit) was asked where only a rebuild is legal
    out_of_host_memory,
    out_of_device_memory,
    vulkan_error,         // any other VkResult failure; see error::vk_result
    out_of_order,         // a call out of the frame order (before begin_frame, twice a frame, after shutdown, ...)
    slot_in_use,          // a per-frame slot's last user has not completed: more frames in flight than configured
    device_lost,          // VK_ERROR_DEVICE_LOST: nothing on this device recovers; shut down and recreate
};

class error_category_impl final : public std::error_category {
public:
    const char* name() const noexcept override { return "rtas"; }
    std::string message(int value) const override {
        switch (static_cast<errc>(value)) {
        case errc::ok: return "ok";
        case errc::invalid_argument: return "invalid argument";
        case errc::non_finite_transform: return "non-finite transform";
        case errc::out_of_range: return "value out of range";
        case errc::capacity_exceeded: return "capacity exceeded";
        case errc::not_found: return "not found";
        case errc::stale_handle: return "stale handle";
        case errc::not_ready: return "not ready";
        case errc::missing_extension: return "missing device extension";
        case errc::missing_feature: return "missing device feature";
        case errc::unsupported: return "unsupported";
        case errc::update_not_allowed: return "update not allowed";
        case errc::out_of_host_memory: return "out of host memory";
        case errc::out_of_device_memory: return "out of device memory";
        case errc::vulkan_error: return "Vulkan error";
        case errc::out_of_order: return "call out of frame order";
        case errc::slot_in_use: return "per-frame slot still in use";
        case errc::device_lost: return "device lost";
        }
        return "unknown rtas error";
    }
};

inline const std::error_category& error_category() noexcept {
    static const error_category_impl category;
    return category;
}

inline std::error_code make_error_code(errc e) noexcept { return {static_cast<int>(e), error_category()}; }

// Maps a failing VkResult onto the closest errc. An allocation refused for fragmentation or for
// maxMemoryAllocationCount (VK_ERROR_TOO_MANY_OBJECTS from vkAllocateMemory) is out of device memory: it clears up
// when memory is freed, so the build queue retries it like one (error::vk_result keeps the driver's word).
constexpr errc errc_from_vk(VkResult r) noexcept {
    switch (r) {
    case VK_SUCCESS: return errc::ok;
    case VK_ERROR_OUT_OF_HOST_MEMORY: return errc::out_of_host_memory;
    case VK_ERROR_OUT_OF_DEVICE_MEMORY:
    case VK_ERROR_FRAGMENTATION:
    case VK_ERROR_TOO_MANY_OBJECTS: return errc::out_of_device_memory;
    case VK_ERROR_EXTENSION_NOT_PRESENT: return errc::missing_extension;
    case VK_ERROR_FEATURE_NOT_PRESENT: return errc::missing_feature;
    case VK_ERROR_DEVICE_LOST: return errc::device_lost;
    default: return errc::vulkan_error;
    }
}

// What a failure means for a retry (the build queue's, the refit's, the compactor's, the allocator's). transient:
// out of host or device memory (may succeed later, once memory is freed or the slice is smaller); input: the job's
// own data is wrong and will fail again (never retried); other: any other failure (a driver error), retried up to
// max_attempts; fatal: the device was lost, nothing succeeds again on it (never retried).
enum class failure_kind : std::uint8_t { transient, input, other, fatal };

// The kind of failure an rtas error code is: out_of_*_memory are transient; argument, range, capacity and update
// errors are the input's; device_lost is fatal; everything else (vulkan_error, ...) is other.
constexpr failure_kind failure_kind_of(errc code) noexcept {
    switch (code) {
    case errc::out_of_host_memory:
    case errc::out_of_device_memory: return failure_kind::transient;
    case errc::invalid_argument:
    case errc::non_finite_transform:
    case errc::out_of_range:
    case errc::capacity_exceeded:
    case errc::update_not_allowed:
    case errc::unsupported: return failure_kind::input;
    case errc::device_lost: return failure_kind::fatal;
    default: return failure_kind::other;
    }
}

// An error: what went wrong (code), the driver's word if it came from a Vulkan call (vk_result), and a message
// for people that names the offending value.
struct error {
    errc code = errc::ok;
    VkResult vk_result = VK_SUCCESS;
    std::string message;

    std::error_code error_code() const noexcept { return make_error_code(code); }
};

inline error make_error(errc code, std::string message, VkResult vk = VK_SUCCESS) {
    return error{code, vk, std::move(message)};
}
inline error make_vk_error(VkResult vk, std::string message) { return error{errc_from_vk(vk), vk, std::move(message)}; }

// What result<T>::error() answers on a value when asserts are compiled out: code ok, message "no error".
inline const error& no_error() {
    static const error none{errc::ok, VK_SUCCESS, "no error"};
    return none;
}

// result<T>: a T or an error, in the spirit of vk-bootstrap's Result<T>. Check with `if (r)` or has_value();
// value() on an error and error() on a value are programmer errors (asserted). error() on a value never reads
// through null: with the assert compiled out it answers no_error() (code ok, message "no error").
// GCC 12's -Wfree-nonheap-object at -O3 follows the variant's error branch of a moved-from result<T> with T's bytes
// and reports an std::string freeing T's fields (a false positive, GCC bug 99098's family); result's own code is
// kept out of it so that engines building with -Werror are not stopped by it.
#if defined(__GNUC__) && !defined(__clang__)
#  pragma GCC diagnostic push
#  pragma GCC diagnostic ignored "-Wfree-nonheap-object"
#endif
template <class T>
class [[nodiscard]] result {
public:
    using value_type = T;

    result(const T& v) : storage_(std::in_place_index<0>, v) {}
    result(T&& v) : storage_(std::in_place_index<0>, std::move(v)) {}
    result(rtas::error e) : storage_(std::in_place_index<1>, std::move(e)) {}
    // A T made in place from args, never moved in (a batch's results are filled where they lie).
    template <class... Args>
    explicit result(std::in_place_t, Args&&... args) : storage_(std::in_place_index<0>, std::forward<Args>(args)...) {}

    bool has_value() const noexcept { return storage_.index() == 0; }
    explicit operator bool() const noexcept { return has_value(); }

    T& value() & { return *checked(); }
    const T& value() const& { return *checked(); }
    T&& value() && { return std::move(*checked()); }
    T* operator->() { return checked(); }
    const T* operator->() const { return checked(); }
    T& operator*() & { return value(); }
    const T& operator*() const& { return value(); }
    T&& operator*() && { return std::move(*checked()); } // std::move(*manager::create(...)) moves, not copies

    const rtas::error& error() const& {
        const rtas::error* e = std::get_if<1>(&storage_);
        RTAS_ASSERT(e != nullptr, "rtas::result: error() on a value");
        return e != nullptr ? *e : no_error();
    }
    // Moves the error out (a copy of no_error() on a value, see above).
    rtas::error error() && {
        rtas::error* e = std::get_if<1>(&storage_);
        RTAS_ASSERT(e != nullptr, "rtas::result: error() on a value");
        return e != nullptr ? std::move(*e) : no_error();
    }
    errc code() const noexcept { return has_value() ? errc::ok : std::get_if<1>(&storage_)->code; }
    VkResult vk_result() const noexcept { return has_value() ? VK_SUCCESS : std::get_if<1>(&storage_)->vk_result; }

private:
    T* checked() {
        RTAS_ASSERT(has_value(), "rtas::result: value() on an error");
        return std::get_if<0>(&storage_);
    }
    const T* checked() const {
        RTAS_ASSERT(has_value(), "rtas::result: value() on an error");
        return std::get_if<0>(&storage_);
    }

    std::variant<T, rtas::error> storage_;
};
#if defined(__GNUC__) && !defined(__clang__)
#  pragma GCC diagnostic pop
#endif

template <>
class [[nodiscard]] result<void> {
public:
    result() = default;
    result(rtas::error e) : error_(std::move(e)) { RTAS_ASSERT(error_.code != errc::ok, "an error needs a code"); }

    bool has_value() const noexcept { return error_.code == errc::ok; }
    explicit operator bool() const noexcept { return has_value(); }
    const rtas::error& error() const& { return error_; }
    rtas::error&& error() && { return std::move(error_); }
    errc code() const noexcept { return error_.code; }
    VkResult vk_result() const noexcept { return error_.vk_result; }

private:
    rtas::error error_{};
};

} // namespace rtas

template <>
struct std::is_error_code_enum<rtas::errc> : std::true_type {};

#endif // RTAS_RESULT_HPP
