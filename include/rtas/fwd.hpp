#ifndef RTAS_FWD_HPP
#define RTAS_FWD_HPP

// Forward declarations of the generic (Vulkan-call-free) rtas types, with the defaults of their template
// parameters. Include this instead of the full headers where only names are needed. Names only: it includes
// nothing but <cstdint>, so it costs next to nothing to parse. basic_tlas_packer's default allocator and the
// tlas_packer alias come with rtas/tlas_packer.hpp (they need <memory>).

#include <cstdint>

namespace rtas {

// handle.hpp
template <class Tag>
struct generational_handle;
struct blas_handle_tag;
struct instance_handle_tag;
using blas_handle = generational_handle<blas_handle_tag>;
using instance_handle = generational_handle<instance_handle_tag>;

// traits.hpp
enum class index_type : std::uint8_t;
struct surface_desc;
struct blas_ref;
struct transform3x4;
template <class T, class Enable = void>
struct transform_adapter;
template <class Mesh>
struct mesh_traits;
template <class DrawContext>
struct draw_traits;
template <class Mesh>
struct mesh_access;
template <class DrawContext>
struct draw_access;

// surface_validator.hpp
struct surface_limits;
struct surface_totals;
enum class surface_rule : std::uint8_t;
struct surface_fault;
class surface_validator;

// mesh_capture.hpp, request_queue.hpp
struct mesh_capture_rules;
struct captured_mesh;
struct mesh_request;
class request_queue;

// blas_entry.hpp, blas_entry_table.hpp, blas_cache_policy.hpp, blas_cache.hpp
enum class blas_state : std::uint8_t;
struct blas_lookup;
template <class Payload>
struct blas_entry;
struct failed_mesh;
template <class Payload>
class basic_blas_entry_table;
struct policy_frame;
struct policy_entry;
struct keep_all_policy;
struct lru_policy;
struct blas_cache_create_info;
template <class Payload, class Policy = keep_all_policy>
class basic_blas_cache;

// build_queue.hpp
struct build_job;
struct build_budget;
struct build_queue_stats;
struct build_queue_create_info;
template <class Handle = blas_handle>
class basic_build_queue;
using build_queue = basic_build_queue<>;

// deferred_delete.hpp
struct invoke_deleter;
struct deferred_delete_create_info;
template <class T, class Deleter = invoke_deleter>
class basic_deferred_delete;

// frame.hpp
class frame_contract;

// instance_record.hpp, tlas_packer.hpp
struct instance_record;
struct pack_stats;
struct tlas_packer_create_info;
template <class Allocator>
class basic_tlas_packer;

} // namespace rtas

#endif // RTAS_FWD_HPP
