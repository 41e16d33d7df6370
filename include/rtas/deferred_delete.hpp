#ifndef RTAS_DEFERRED_DELETE_HPP
#define RTAS_DEFERRED_DELETE_HPP

// Deferred destruction keyed by frame number or timeline-semaphore value.
//
// retire(object, value): `value` is the frame (or timeline value) whose completion ends every GPU use of the
// object -- with N frames in flight that is the frame that last recorded a use, not "the previous fence". collect(
// completed) destroys exactly the objects with value <= completed, each once, never earlier, so an object used by
// any of several frames in flight outlives all of them.
//
// Storage is a FIFO ring: retire and collect are amortised O(1) and allocation-free once the ring has grown to the
// peak number of pending objects. Values are expected to be non-decreasing; a value lower than the newest pending
// one is raised to it (destroyed no earlier than asked, possibly later), which keeps the FIFO order.
// Not thread-safe: one owner thread (typically the render thread).

#include <cstddef>
#include <cstdint>
#include <functional>
#include <optional>
#include <type_traits>
#include <utility>
#include <vector>

#include "rtas/config.hpp"
#include "rtas/fwd.hpp"

namespace rtas {

// Default deleter: calls the object (for callables such as a captured lambda), i.e. std::invoke(object).
// Engines normally supply their own, e.g. a struct holding a dispatch-table pointer and a VkDevice.
struct invoke_deleter {
    template <class T>
    void operator()(T&& object) const {
        std::invoke(std::forward<T>(object));
    }
};

struct deferred_delete_create_info {
    // Pending objects the ring holds before its first growth (grows x2 afterwards).
    std::size_t initial_capacity = 64;
    // If true, the destructor asserts that nothing is pending (the engine must call flush() after its device-idle
    // wait); if false, the destructor calls flush() itself, assuming the device is idle by then.
    bool assert_empty_on_destroy = false;
};

// basic_deferred_delete<T, Deleter>: owns retired T until their value completes, then calls deleter(std::move(t)).
// T must be move-constructible. Deleter may be stateful (stored by value, reachable through deleter()); it is called
// exactly once per retired object, from collect(), flush() or the destructor.
template <class T, class Deleter>
class basic_deferred_delete {
    static_assert(std::is_move_constructible_v<T>, "rtas::basic_deferred_delete<T>: T must be move-constructible");
    static_assert(std::is_invocable_v<Deleter&, T&&>, "rtas::basic_deferred_delete<T, Deleter>: Deleter must be "
                                                       "callable with T&&");

public:
    using value_type = T;
    using deleter_type = Deleter;

    explicit basic_deferred_delete(const deferred_delete_create_info& info = {}, Deleter del = Deleter{})
        : deleter_(std::move(del)), assert_empty_(info.assert_empty_on_destroy) {
        std::size_t cap = 1;
        while (cap < info.initial_capacity) cap *= 2;
        ring_.resize(cap);
    }
    basic_deferred_delete(const basic_deferred_delete&) = delete;
    basic_deferred_delete& operator=(const basic_deferred_delete&) = delete;
    // Allocation-free, so truly noexcept when Deleter's move is. The moved-from ring stays usable: empty, capacity
    // 0, its first retire allocates.
    basic_deferred_delete(basic_deferred_delete&& o) noexcept(std::is_nothrow_move_constructible_v<Deleter>)
        : ring_(std::move(o.ring_)), head_(o.head_), size_(o.size_), newest_(o.newest_),
          deleter_(std::move(o.deleter_)), assert_empty_(o.assert_empty_) {
        std::vector<node>().swap(o.ring_);
        o.head_ = o.size_ = 0;
        o.newest_ = 0;
    }
    basic_deferred_delete& operator=(basic_deferred_delete&&) = delete;
    // Destroys everything still pending (or asserts it is empty, see deferred_delete_create_info).
    ~basic_deferred_delete() {
        if (assert_empty_) RTAS_ASSERT(size_ == 0, "rtas::deferred_delete destroyed with pending objects");
        flush();
    }

    // Takes ownership of object until `value` completes. Amortised O(1); allocates only when the ring grows. If
    // that growth throws std::bad_alloc, the ring and `object` are unchanged.
    void retire(T&& object, std::uint64_t value) {
        if (size_ != 0 && value < newest_) value = newest_;
        newest_ = value;
        if (size_ == ring_.size()) grow();
        node& n = ring_[(head_ + size_) & (ring_.size() - 1)];
        n.value = value;
        n.object.emplace(std::move(object));
        ++size_;
    }

    // Destroys every pending object whose value <= completed_value, oldest first. Returns how many.
    std::size_t collect(std::uint64_t completed_value) {
        std::size_t n = 0;
        while (size_ != 0 && ring_[head_].value <= completed_value) {
            pop_front();
            ++n;
        }
        return n;
    }

    // Destroys everything pending, regardless of value (shutdown, after the device is idle). Returns how many.
    std::size_t flush() {
        const std::size_t n = size_;
        while (size_ != 0) pop_front();
        return n;
    }

    std::size_t size() const noexcept { return size_; }
    bool empty() const noexcept { return size_ == 0; }
    // Current ring capacity (objects pending before the next growth).
    std::size_t capacity() const noexcept { return ring_.size(); }
    // Value of the oldest pending object; only meaningful when !empty().
    std::uint64_t oldest_value() const noexcept { return size_ ? ring_[head_].value : 0; }

    Deleter& deleter() noexcept { return deleter_; }
    const Deleter& deleter() const noexcept { return deleter_; }

private:
    struct node {
        std::uint64_t value = 0;
        std::optional<T> object;
    };

    void pop_front() {
        node& n = ring_[head_];
        // Take the object out first so a deleter that retires more objects sees a consistent ring.
        T object = std::move(*n.object);
        n.object.reset();
        head_ = (head_ + 1) & (ring_.size() - 1);
        --size_;
        std::invoke(deleter_, std::move(object));
    }

    void grow() {
        std::vector<node> bigger(ring_.empty() ? 1 : ring_.size() * 2);
        for (std::size_t i = 0; i < size_; ++i) {
            node& from = ring_[(head_ + i) & (ring_.size() - 1)];
            bigger[i].value = from.value;
            bigger[i].object.emplace(std::move(*from.object));
            from.object.reset();
        }
        ring_.swap(bigger);
        head_ = 0;
    }

    std::vector<node> ring_;
    std::size_t head_ = 0;
    std::size_t size_ = 0;
    std::uint64_t newest_ = 0;
    Deleter deleter_;
    bool assert_empty_ = false;
};

} // namespace rtas

#endif // RTAS_DEFERRED_DELETE_HPP
