#ifndef RTAS_REQUEST_QUEUE_HPP
#define RTAS_REQUEST_QUEUE_HPP

// Mesh requests handed from loader threads to the render thread. Any number of threads push captured meshes
// (rtas::capture_mesh, rtas/mesh_capture.hpp) with a priority; one thread, the owner of the BLAS cache, drains them
// at the start of its frame and submits each to the cache (blas_cache::request(captured_mesh&&, ...)) and its build
// queue. The mesh objects are never touched after their capture.
//
// Thread safety: push and size may be called from any thread at any time; drain from one thread at a time. One
// mutex guards a vector; drain swaps it out under the lock and calls f outside it, so a slow f never blocks a
// pusher. Requests are handed to f in the order they were pushed (per pusher, and across pushers in the order their
// pushes took the lock). drain is allocation-free once both buffers have reached the peak count; push allocates only
// past that peak. Exceptions: std::bad_alloc from push propagates with the queue unchanged.

#include <cstddef>
#include <cstdint>
#include <mutex>
#include <utility>
#include <vector>

#include "rtas/mesh_capture.hpp"

namespace rtas {

// One pushed request: the captured mesh and the priority its build job gets (build_job::priority).
struct mesh_request {
    captured_mesh mesh;
    std::uint32_t priority = 0;
};

class request_queue {
public:
    request_queue() = default;
    request_queue(const request_queue&) = delete;
    request_queue& operator=(const request_queue&) = delete;

    // Queues one request. Any thread.
    void push(captured_mesh&& mesh, std::uint32_t priority = 0) {
        std::lock_guard<std::mutex> lock(mutex_);
        pending_.push_back(mesh_request{std::move(mesh), priority});
    }

    // Calls f(mesh_request&&) for every request pushed before the call took the lock, oldest first, and returns how
    // many. Requests pushed while f runs wait for the next drain. One thread at a time (the cache's owner).
    template <class F>
    std::size_t drain(F&& f) {
        draining_.clear();
        {
            std::lock_guard<std::mutex> lock(mutex_);
            draining_.swap(pending_);
        }
        for (mesh_request& r : draining_) f(std::move(r));
        const std::size_t n = draining_.size();
        draining_.clear(); // the captures' vectors are freed here, on the draining thread
        return n;
    }

    // Requests pushed and not yet drained. Any thread; stale as soon as it returns.
    std::size_t size() const {
        std::lock_guard<std::mutex> lock(mutex_);
        return pending_.size();
    }

private:
    mutable std::mutex mutex_;
    std::vector<mesh_request> pending_;  // guarded by mutex_
    std::vector<mesh_request> draining_; // the draining thread's only
};

} // namespace rtas

#endif // RTAS_REQUEST_QUEUE_HPP
