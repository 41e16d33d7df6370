#ifndef RTAS_DETAIL_OWNED_STATE_HPP
#define RTAS_DETAIL_OWNED_STATE_HPP

// Internal: the whole state of a move-only owner of resources, as one value. Not part of the public API.

#include <type_traits>
#include <utility>

namespace rtas::detail {

// Holds a State (all of an owner's members, so a member added to it moves too: no member list to keep in step) and
// frees what it holds with Release{}(state) on destruction and before a move assignment. A move takes the state
// whole and leaves the source a default State, which must hold nothing. Copies are deleted. Move assignment is
// noexcept exactly when Release is.
template <class State, class Release>
class owned_state {
public:
    owned_state() = default;
    owned_state(const owned_state&) = delete;
    owned_state& operator=(const owned_state&) = delete;
    owned_state(owned_state&& o) noexcept : v_(std::exchange(o.v_, State{})) {}
    owned_state& operator=(owned_state&& o) noexcept(noexcept(Release{}(std::declval<State&>()))) {
        if (this != &o) {
            Release{}(v_);
            v_ = std::exchange(o.v_, State{});
        }
        return *this;
    }
    ~owned_state() { Release{}(v_); }

    State* operator->() noexcept { return &v_; }
    const State* operator->() const noexcept { return &v_; }

private:
    State v_{};
};

} // namespace rtas::detail

#endif // RTAS_DETAIL_OWNED_STATE_HPP
