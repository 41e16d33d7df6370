#ifndef RTAS_INSTANCE_DECISION_HPP
#define RTAS_INSTANCE_DECISION_HPP

// The retained instance set's build decision: what its TLAS needs this frame. A pure function, rtas::decide, over
// the set's state (instance_set_status) and the engine's update_policy, so the Vulkan layer and the tests can ask
// it about any state. It answers none when nothing changed since the last build (the previous TLAS is still
// exact: record nothing); a rebuild on the first build, on request, when the slot count grew past the built count,
// when holes are inactive and a slot changed between active and inactive, when dead holes exceed
// update_policy::max_hole_fraction of the built count, when refit quality has degraded (summed instance-box growth
// since the build passes update_policy::max_growth) or after update_policy::max_updates updates; otherwise an
// update. Each answer names its reason (build_reason).

#include <cstddef>
#include <cstdint>

namespace rtas {

enum class build_action : std::uint8_t {
    none,    // nothing changed since the last build: record no build, the last TLAS is exact
    update,  // refit the last TLAS (VK_BUILD_ACCELERATION_STRUCTURE_MODE_UPDATE_KHR) with the same count
    rebuild, // full build (slots were compacted and reordered by this collect)
};

constexpr const char* to_string(build_action a) noexcept {
    switch (a) {
    case build_action::none: return "none";
    case build_action::update: return "update";
    case build_action::rebuild: return "rebuild";
    }
    return "?";
}

enum class build_reason : std::uint8_t {
    unchanged,        // none: no record changed
    changed,          // update: records changed, no rebuild rule fired
    first_build,      // no TLAS has been built from this set
    requested,        // request_rebuild() or abandon()
    count_grew,       // slots were added past the built count
    activity_changed, // hole_address 0 and a slot changed between active and inactive (VUID-...-pInfos-03663/03664)
    holes,            // dead holes exceed max_hole_fraction of the built count
    degraded,         // summed instance-box growth passes max_growth
    update_limit,     // max_updates consecutive updates since the last build
};

constexpr const char* to_string(build_reason r) noexcept {
    switch (r) {
    case build_reason::unchanged: return "unchanged";
    case build_reason::changed: return "changed";
    case build_reason::first_build: return "first build";
    case build_reason::requested: return "requested";
    case build_reason::count_grew: return "count grew";
    case build_reason::activity_changed: return "activity changed";
    case build_reason::holes: return "holes";
    case build_reason::degraded: return "degraded";
    case build_reason::update_limit: return "update limit";
    }
    return "?";
}

struct build_decision {
    build_action action = build_action::none;
    build_reason reason = build_reason::unchanged;

    friend constexpr bool operator==(const build_decision&, const build_decision&) = default;
};

// When to rebuild instead of updating. The whole rule is rtas::decide below.
struct update_policy {
    // Rebuild when dead holes (removed instances' slots) exceed this fraction of the built count. Holes cost trace
    // time (degenerate instances still sit in the tree) and the slots they hold; 0 rebuilds on any dead hole.
    double max_hole_fraction = 0.25;
    // Rebuild when the summed growth of instance boxes since the build -- per slot, the half-perimeter of (box at
    // the build joined with the box now) minus that of the box at the build -- exceeds this fraction of the summed
    // half-perimeters at the build plus that of the scene's box. 1.0: on average every box has doubled its extent,
    // so the refit's nodes overlap about as much again as the built tree's.
    double max_growth = 1.0;
    // Rebuild after this many consecutive updates; 0: no limit (the growth rule measures what the limit guesses).
    std::uint32_t max_updates = 0;
};

// What the decision reads of a set (instance_set::status()).
struct instance_set_status {
    bool built = false;              // a build has been decided since creation
    bool rebuild_requested = false;  // request_rebuild() / abandon() pending
    bool inactive_holes = false;     // hole_address is 0: holes are inactive instances
    std::uint32_t slots = 0;         // records in the array (the next TLAS's instance count unless it rebuilds)
    std::uint32_t built_slots = 0;   // records of the last build
    std::uint32_t dead_holes = 0;    // slots below built_slots with no instance
    std::uint32_t activity_flips = 0; // slots below built_slots whose active/inactive state differs from the build
    std::uint32_t updates = 0;       // consecutive updates since the last build
    std::size_t dirty = 0;           // records changed since the last collect
    double growth = 0;               // summed box growth since the build
    double built_extent = 0;         // summed half-perimeters at the build plus the scene box's
};

// The update-versus-rebuild rule: pure, so the Vulkan layer and the tests can ask it about any state.
constexpr build_decision decide(const update_policy& p, const instance_set_status& s) noexcept {
    if (!s.built) return {build_action::rebuild, build_reason::first_build};
    if (s.rebuild_requested) return {build_action::rebuild, build_reason::requested};
    if (s.slots > s.built_slots) return {build_action::rebuild, build_reason::count_grew};
    if (s.inactive_holes && s.activity_flips != 0) return {build_action::rebuild, build_reason::activity_changed};
    if (s.dirty == 0) return {build_action::none, build_reason::unchanged};
    if (double(s.dead_holes) > p.max_hole_fraction * double(s.built_slots))
        return {build_action::rebuild, build_reason::holes};
    if (s.growth > p.max_growth * s.built_extent) return {build_action::rebuild, build_reason::degraded};
    if (p.max_updates != 0 && s.updates >= p.max_updates) return {build_action::rebuild, build_reason::update_limit};
    return {build_action::update, build_reason::changed};
}

} // namespace rtas

#endif // RTAS_INSTANCE_DECISION_HPP
