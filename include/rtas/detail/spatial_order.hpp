#ifndef RTAS_DETAIL_SPATIAL_ORDER_HPP
#define RTAS_DETAIL_SPATIAL_ORDER_HPP

// The TLAS packer's Morton ordering: translations are staged by index (put), their bounds kept on the fly; sort(n)
// quantises each over the bounds to 21 bits per axis, interleaves them into a 63-bit Morton code and radix-sorts
// (code, index) pairs, stable for equal codes (so equal translations keep their staging order). keys() and order()
// are the sorted codes and indices. All storage is reused: no allocation once the peak count is reached.

#include <cstddef>
#include <cstdint>
#include <vector>

#include "rtas/detail/morton.hpp"
#include "rtas/traits.hpp"

namespace rtas::detail {

class spatial_order {
public:
    void reserve(std::size_t n) {
        if (pos_.size() < n) pos_.resize(n);
        keys_.reserve(n);
        order_.reserve(n);
        tmp_keys_.reserve(n);
        tmp_order_.reserve(n);
    }
    // Translations that put() may stage without grow().
    std::size_t capacity() const noexcept { return pos_.size(); }
    void grow(std::size_t n) {
        if (pos_.size() < n) pos_.resize(n);
    }

    // Stages the translation of t as entry i (i < capacity()); i == 0 starts new bounds.
    void put(std::size_t i, const transform3x4& t) noexcept {
        const position p{{t.m[0][3], t.m[1][3], t.m[2][3]}};
        if (i == 0) {
            for (int a = 0; a < 3; ++a) lo_[a] = hi_[a] = p.v[a];
        } else {
            for (int a = 0; a < 3; ++a) {
                lo_[a] = p.v[a] < lo_[a] ? p.v[a] : lo_[a];
                hi_[a] = p.v[a] > hi_[a] ? p.v[a] : hi_[a];
            }
        }
        pos_[i] = p;
    }

    // Morton codes of entries [0, n), radix-sorted with their indices into keys() and order().
    void sort(std::size_t n) {
        constexpr double cells = double((1u << morton_bits_per_axis) - 1);
        double lo[3], scale[3];
        for (int a = 0; a < 3; ++a) {
            lo[a] = double(lo_[a]);
            const double extent = double(hi_[a]) - double(lo_[a]);
            scale[a] = extent > 0 ? cells / extent : 0.0;
        }
        keys_.resize(n);
        order_.resize(n);
        for (std::size_t i = 0; i < n; ++i) {
            const float* p = pos_[i].v;
            const auto qx = static_cast<std::uint32_t>((double(p[0]) - lo[0]) * scale[0]);
            const auto qy = static_cast<std::uint32_t>((double(p[1]) - lo[1]) * scale[1]);
            const auto qz = static_cast<std::uint32_t>((double(p[2]) - lo[2]) * scale[2]);
            keys_[i] = morton3_lut(qx, qy, qz);
            order_[i] = static_cast<std::uint32_t>(i);
        }
        radix_sort_pairs(keys_, order_, tmp_keys_, tmp_order_);
    }

    // After sort: the codes in order, and the staged index of each (the caller may shrink order()).
    const std::vector<std::uint64_t>& keys() const noexcept { return keys_; }
    std::vector<std::uint32_t>& order() noexcept { return order_; }
    const std::vector<std::uint32_t>& order() const noexcept { return order_; }

private:
    struct position {
        float v[3];
    };
    std::vector<position> pos_; // staged translations
    float lo_[3]{}, hi_[3]{};   // their bounds
    std::vector<std::uint64_t> keys_, tmp_keys_;
    std::vector<std::uint32_t> order_, tmp_order_;
};

} // namespace rtas::detail

#endif // RTAS_DETAIL_SPATIAL_ORDER_HPP
