#ifndef RTAS_DETAIL_INSTANCE_MESHES_HPP
#define RTAS_DETAIL_INSTANCE_MESHES_HPP

// Internal: the retained instance set's mesh -> instances index. One entry per mesh that has instances or a ready
// BLAS (its address and object-space box, remembered for later adds), found by the mesh key's 64 bits, and an
// intrusive doubly linked list per mesh through the set's instance nodes (any vector of nodes with `mesh`, `prev`
// and `next` indices), so a mesh event touches exactly that mesh's instances. An entry with no instance and no
// ready BLAS carries nothing and is released. reserve_one() before add(): add, link and unlink never allocate.

#include <algorithm>
#include <concepts>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "rtas/aabb.hpp"
#include "rtas/detail/hash.hpp"
#include "rtas/handle.hpp"

namespace rtas::detail {

// Mesh keys the set accepts: unsigned integers (mesh_traits::key, blas_cache::pointer_key) and blas_handle.
template <class K>
concept instance_mesh_key = std::unsigned_integral<K> || std::same_as<K, blas_handle>;

template <class K>
constexpr std::uint64_t mesh_key_bits(const K& k) noexcept {
    if constexpr (std::same_as<K, blas_handle>) return handle_bits(k);
    else return static_cast<std::uint64_t>(k);
}

// Room for `size + 1` elements, growing geometrically (a reserve of exactly size + 1 would copy per add).
template <class V>
void room_for_one(V& v, std::size_t size) {
    if (v.capacity() > size) return;
    v.reserve(std::max<std::size_t>(2 * v.capacity(), std::max<std::size_t>(size + 1, 16)));
}

template <class MeshKey>
class instance_meshes {
public:
    static constexpr std::uint32_t npos = flat_u64_map::npos;

    struct entry {
        MeshKey key{};
        std::uint64_t bits = 0;
        std::uint64_t address = 0;
        aabb bounds{};              // known (detail::known) or empty: set_bounds stores any other box as empty
        centred_box box{};          // bounds, as the refit-quality rule computes with it (set_bounds keeps both)
        std::uint32_t first = npos; // first instance (node index)
        std::uint32_t instances = 0;
        bool ready = false;
        bool used = false;          // the entry is in the map

        void set_bounds(const aabb& b) noexcept {
            bounds = known_or_empty(b);
            box = centred(bounds);
        }
    };

    void reserve(std::size_t n) { map_.reserve(std::min<std::size_t>(n, 1u << 16)); }
    // Room for one more entry, and for its index in the free list once released.
    void reserve_one() {
        room_for_one(entries_, entries_.size());
        room_for_one(free_, entries_.size());
        map_.reserve(map_.size() + 1);
    }

    // The entry of the mesh whose key has these bits, or npos.
    std::uint32_t find(std::uint64_t bits) const noexcept { return map_.find(bits); }
    entry& operator[](std::uint32_t m) noexcept { return entries_[m]; }
    const entry& operator[](std::uint32_t m) const noexcept { return entries_[m]; }

    // A new entry (after reserve_one: allocation-free), not ready, with no instance.
    std::uint32_t add(const MeshKey& key, std::uint64_t bits) {
        std::uint32_t m;
        if (!free_.empty()) {
            m = free_.back();
            free_.pop_back();
        } else {
            entries_.emplace_back();
            m = static_cast<std::uint32_t>(entries_.size() - 1);
        }
        entries_[m] = entry{};
        entries_[m].key = key;
        entries_[m].bits = bits;
        entries_[m].used = true;
        map_.insert_or_assign(bits, m);
        return m;
    }
    // Forgets entry m if it has no instance and no ready BLAS.
    void release_if_unused(std::uint32_t m) noexcept {
        entry& me = entries_[m];
        if (!me.used || me.instances != 0 || me.ready) return;
        map_.erase(me.bits);
        me.used = false;
        free_.push_back(m); // capacity reserved with the entry
    }

    // Puts node n at the front of mesh m's list.
    template <class Nodes>
    void link(Nodes& nodes, std::uint32_t n, std::uint32_t m) noexcept {
        entry& me = entries_[m];
        auto& nd = nodes[n];
        nd.prev = npos;
        nd.next = me.first;
        if (me.first != npos) nodes[me.first].prev = n;
        me.first = n;
        ++me.instances;
    }
    // Takes node n out of its mesh's list.
    template <class Nodes>
    void unlink(Nodes& nodes, std::uint32_t n) noexcept {
        auto& nd = nodes[n];
        entry& me = entries_[nd.mesh];
        if (nd.prev != npos) nodes[nd.prev].next = nd.next;
        else me.first = nd.next;
        if (nd.next != npos) nodes[nd.next].prev = nd.prev;
        nd.prev = nd.next = npos;
        --me.instances;
    }
    // Calls f(node index) for every instance of mesh m.
    template <class Nodes, class F>
    void for_each_instance(const Nodes& nodes, std::uint32_t m, F&& f) const {
        for (std::uint32_t n = entries_[m].first; n != npos; n = nodes[n].next) f(n);
    }

private:
    std::vector<entry> entries_;
    std::vector<std::uint32_t> free_;
    flat_u64_map map_; // mesh key bits -> entries_ index
};

} // namespace rtas::detail

#endif // RTAS_DETAIL_INSTANCE_MESHES_HPP
