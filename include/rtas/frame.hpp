#ifndef RTAS_FRAME_HPP
#define RTAS_FRAME_HPP

// The frame contract: which frame is being recorded, which frames the GPU has completed, and which per-frame slot
// (TLAS instance segment, TLAS) the current frame may write. One small value the manager owns and every per-frame
// component consults, so that no builder guesses a slot from `frame % frames_in_flight`.
//
// A slot may be written by frame N only when the frame that used it last has completed (its value <= completed):
// then the host may overwrite its memory and the GPU needs no dependency on that frame's readers. acquire() picks
// such a slot (the one free longest); when none is free it is an error, never a silent overwrite. So the contract
// holds for any frame numbering that increases (timeline values stepping by 2 or more, skipped frames), and an
// engine with more frames in flight than configured gets errc::slot_in_use instead of corrupted instance data.
//
// No Vulkan calls. Plain value type: copyable; not thread-safe (one render thread).

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "rtas/config.hpp"
#include "rtas/result.hpp"

namespace rtas {

// One per-frame slot, handed to the frame that writes it.
struct frame_slot {
    std::uint64_t frame = 0;        // the frame that writes the slot
    std::uint32_t index = 0;        // in [0, frames_in_flight)
    std::uint64_t previous = 0;     // the frame that used the slot before (0: none)
    // Whether `previous` has completed on the GPU. Always true for slots from frame_contract::acquire; false only
    // for unchecked_slot, where nobody knows (consumers then keep a GPU dependency on that frame's readers).
    bool previous_complete = true;
};

// The slot frame % frames_in_flight, with nothing known about its previous user: for components used without a
// frame_contract, whose caller promises the documented fence wait (frame - frames_in_flight completed).
constexpr frame_slot unchecked_slot(std::uint64_t frame, std::uint32_t frames_in_flight) noexcept {
    const std::uint32_t f = frames_in_flight == 0 ? 1u : frames_in_flight;
    return {frame, static_cast<std::uint32_t>(frame % f), frame >= f ? frame - f : 0, false};
}

class frame_contract {
public:
    // frames_in_flight: slots to hand out (>= 1; 0 is treated as 1, callers validate their create-info first).
    explicit frame_contract(std::uint32_t frames_in_flight = default_frames_in_flight)
        : last_user_(frames_in_flight == 0 ? 1u : frames_in_flight, 0) {}

    // Starts `frame`, given that every frame <= completed has finished on the GPU (0: none yet). Errors:
    // errc::out_of_order for frame 0, a frame not after the previous one, completed >= frame, or completed below
    // the previous completed value; frame() and completed() keep their values and no frame is current (acquire
    // fails until a begin succeeds), so nothing is recorded under a frame number the engine did not mean. The frame
    // that was current stays abandonable(): abandon() can still roll back its slot.
    result<void> begin(std::uint64_t frame, std::uint64_t completed) {
        auto r = check_begin(frame, completed);
        if (!r) {
            in_frame_ = false;
            return r;
        }
        frame_ = frame;
        completed_ = completed;
        in_frame_ = true;
        open_ = true;
        acquired_ = npos;
        return {};
    }

    // The slot this frame writes: the same slot on every call within one frame; otherwise the slot free longest
    // among those whose last user has completed. Errors, nothing acquired: errc::out_of_order outside a frame
    // (before begin, after abandon); errc::slot_in_use when every slot's last user is still in flight (more frames
    // in flight than frames_in_flight, or `completed` not advanced by the engine's fence waits).
    result<frame_slot> acquire() {
        if (!in_frame_) return make_error(errc::out_of_order, "no frame is being recorded: call begin_frame first");
        if (acquired_ == npos) {
            std::uint32_t best = npos;
            for (std::uint32_t i = 0; i < last_user_.size(); ++i)
                if (last_user_[i] <= completed_ && (best == npos || last_user_[i] < last_user_[best])) best = i;
            if (best == npos) {
                std::string users;
                for (std::uint64_t u : last_user_) users += (users.empty() ? "" : ", ") + std::to_string(u);
                return make_error(errc::slot_in_use,
                                  "frame " + std::to_string(frame_) + ": every per-frame slot is still in use (last "
                                  "used by frames " + users + ", completed " + std::to_string(completed_) +
                                  "): more frames in flight than frames_in_flight = " +
                                  std::to_string(last_user_.size()) + ", or `completed` was not advanced");
            }
            acquired_ = best;
            previous_ = last_user_[best];
            last_user_[best] = frame_;
        }
        return frame_slot{frame_, acquired_, previous_, true};
    }

    // Ends the current frame without submitting it (the engine dropped its command buffer): the slot it acquired goes
    // back to its previous user, and no slot can be acquired until the next begin. The frame number stays used.
    void abandon() noexcept {
        if (acquired_ != npos) last_user_[acquired_] = previous_;
        acquired_ = npos;
        in_frame_ = false;
        open_ = false;
    }

    std::uint64_t frame() const noexcept { return frame_; }         // the current (or last) frame; 0 before any
    std::uint64_t completed() const noexcept { return completed_; } // every frame <= this has completed
    std::uint32_t frames_in_flight() const noexcept { return static_cast<std::uint32_t>(last_user_.size()); }
    bool in_frame() const noexcept { return in_frame_; }            // between begin and the next begin / abandon
    // The last frame begun and not abandoned, current or ended by a failed begin: abandon() may still undo it.
    bool abandonable() const noexcept { return open_; }
    bool acquired() const noexcept { return acquired_ != npos; }    // this frame holds a slot
    bool is_complete(std::uint64_t frame) const noexcept { return frame <= completed_; }
    // The frame that last acquired slot i (0: none).
    std::uint64_t last_user(std::uint32_t i) const noexcept { return i < last_user_.size() ? last_user_[i] : 0; }

private:
    result<void> check_begin(std::uint64_t frame, std::uint64_t completed) const {
        if (frame == 0) return make_error(errc::out_of_order, "begin_frame: frames are numbered from 1 (completed 0 means none)");
        if (frame_ != 0 && frame <= frame_)
            return make_error(errc::out_of_order, "begin_frame: frame " + std::to_string(frame) +
                                                      " is not after the previous frame " + std::to_string(frame_));
        if (completed >= frame)
            return make_error(errc::out_of_order, "begin_frame: completed " + std::to_string(completed) +
                                                      " must be below frame " + std::to_string(frame) +
                                                      " (the frame being recorded cannot have completed)");
        if (completed < completed_)
            return make_error(errc::out_of_order, "begin_frame: completed " + std::to_string(completed) +
                                                      " went backwards (was " + std::to_string(completed_) + ")");
        return {};
    }

    static constexpr std::uint32_t npos = 0xFFFFFFFFu;
    std::vector<std::uint64_t> last_user_;
    std::uint64_t frame_ = 0;
    std::uint64_t completed_ = 0;
    std::uint64_t previous_ = 0; // last_user_[acquired_] before this frame took it
    std::uint32_t acquired_ = npos;
    bool in_frame_ = false;
    bool open_ = false; // abandonable()
};

} // namespace rtas

#endif // RTAS_FRAME_HPP
