#ifndef RTAS_VULKAN_VISIBLE_MESH_LOOKUP_HPP
#define RTAS_VULKAN_VISIBLE_MESH_LOOKUP_HPP

// Internal: the BLAS lookup the manager hands the TLAS packer in build_tlas. For each render object's mesh it asks
// `request(mesh)` (the manager's request at visible priority: a miss queues the mesh) and answers the packer with
// the BLAS reference (not ready: the object is skipped this frame). It counts into the frame's tlas_report: meshes
// the cache rejected (bad_meshes, first_error) and meshes whose build was given up on (failed_meshes), once per
// render object.
//
// Memo: render objects of one mesh usually come in a row, so the answer for the previous object's mesh is reused
// while the mesh object (its address) is the same. Within one pack a mesh address names one mesh (the engine frees
// nothing while it packs) -- unless draw_traits::mesh returns a mesh by value, whose temporaries may share an
// address: for such draw contexts memoizes_v is false and every object is looked up.
//
// One object per build_tlas pass; restart() before packing again (the overflow retry counts afresh).

#include <cstdint>
#include <memory>
#include <type_traits>
#include <utility>

#include "rtas/blas_cache.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/manager_types.hpp"

namespace rtas::vk::detail {

// Whether a draw context's mesh answers name the mesh object itself (reference, pointer, shared_ptr).
template <class DrawContext>
inline constexpr bool memoizes_v = [] {
    using D = draw_access<DrawContext>;
    using answer = decltype(D::mesh_of(std::declval<const typename D::object&>()));
    using bare = std::remove_cvref_t<answer>;
    return std::is_lvalue_reference_v<answer> || std::is_pointer_v<bare> || requires(bare m) { m.get(); };
}();

template <bool Memoize, class Request>
class visible_mesh_lookup {
public:
    // `request(mesh)` returns result<blas_lookup>; `report` receives the counts and must outlive this object.
    visible_mesh_lookup(Request request, tlas_report& report) : request_(std::move(request)), report_(&report) {}

    template <class MeshRef>
    blas_ref operator()(const MeshRef& mesh) {
        const void* id = Memoize ? address_of(mesh) : nullptr;
        if (id != nullptr && id == last_mesh_) {
            count(last_answer_);
            return last_ref_;
        }
        last_mesh_ = id;
        last_ref_ = {};
        auto r = request_(mesh);
        if (!r) {
            if (!report_->first_error) report_->first_error = r.error();
            last_answer_ = answer::bad;
            count(last_answer_);
            return {};
        }
        last_answer_ = r->state == blas_state::failed ? answer::failed : answer::ok;
        count(last_answer_);
        if (r->ready()) last_ref_ = r->ref();
        return last_ref_;
    }

    // Forgets the memo (the report is the caller's to reset).
    void restart() noexcept {
        last_mesh_ = nullptr;
        last_ref_ = {};
        last_answer_ = answer::ok;
    }

private:
    enum class answer : std::uint8_t { ok, bad, failed };

    void count(answer a) noexcept {
        report_->bad_meshes += a == answer::bad;
        report_->failed_meshes += a == answer::failed;
    }
    // The address of the mesh object a draw_traits::mesh answer names (reference, pointer or shared_ptr).
    template <class MeshRef>
    static const void* address_of(const MeshRef& mesh) noexcept {
        if constexpr (std::is_pointer_v<MeshRef>) return static_cast<const void*>(mesh);
        else if constexpr (requires { mesh.get(); }) return static_cast<const void*>(mesh.get());
        else return static_cast<const void*>(std::addressof(mesh));
    }

    Request request_;
    tlas_report* report_;
    const void* last_mesh_ = nullptr;
    blas_ref last_ref_{};
    answer last_answer_ = answer::ok;
};

} // namespace rtas::vk::detail

#endif // RTAS_VULKAN_VISIBLE_MESH_LOOKUP_HPP
