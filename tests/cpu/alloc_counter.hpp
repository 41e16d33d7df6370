#ifndef RTAS_TESTS_CPU_ALLOC_COUNTER_HPP
#define RTAS_TESTS_CPU_ALLOC_COUNTER_HPP

// Counts global operator new calls, to prove steady-state paths allocation-free, and fails one on request, to
// prove state stays consistent when std::bad_alloc propagates. Include in exactly one translation unit of a test
// executable (it replaces the global allocation functions).

#include <cstddef>
#include <cstdlib>
#include <new>

namespace test {
inline std::size_t allocations = 0;
// 0: off. n: the n-th operator new from now fails (the throwing forms throw std::bad_alloc, the nothrow forms
// return null), once; then 0 again.
inline std::size_t fail_in = 0;
inline bool take_failure() noexcept { return fail_in != 0 && --fail_in == 0; }
} // namespace test

// noinline: GCC 12 at -O2 and above otherwise inlines these pairs into callers and reports free() of an
// operator-new pointer (-Wmismatched-new-delete), which is exactly what a malloc-backed replacement does.
[[gnu::noinline]] void* operator new(std::size_t n) {
    ++test::allocations;
    if (test::take_failure()) throw std::bad_alloc{};
    if (void* p = std::malloc(n ? n : 1)) return p;
    throw std::bad_alloc{};
}
[[gnu::noinline]] void* operator new[](std::size_t n) {
    ++test::allocations;
    if (test::take_failure()) throw std::bad_alloc{};
    if (void* p = std::malloc(n ? n : 1)) return p;
    throw std::bad_alloc{};
}
// The nothrow and aligned forms too: every operator new of the program must pair with these deletes (AddressSanitizer
// reports a mismatch otherwise, e.g. std::stable_sort's nothrow temporary buffer).
[[gnu::noinline]] void* operator new(std::size_t n, const std::nothrow_t&) noexcept {
    ++test::allocations;
    if (test::take_failure()) return nullptr;
    return std::malloc(n ? n : 1);
}
[[gnu::noinline]] void* operator new[](std::size_t n, const std::nothrow_t&) noexcept {
    ++test::allocations;
    if (test::take_failure()) return nullptr;
    return std::malloc(n ? n : 1);
}
[[gnu::noinline]] void* operator new(std::size_t n, std::align_val_t a) {
    ++test::allocations;
    if (test::take_failure()) throw std::bad_alloc{};
    const std::size_t al = static_cast<std::size_t>(a);
    if (void* p = std::aligned_alloc(al, (n + al - 1) / al * al)) return p;
    throw std::bad_alloc{};
}
[[gnu::noinline]] void* operator new[](std::size_t n, std::align_val_t a) { return operator new(n, a); }
[[gnu::noinline]] void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
[[gnu::noinline]] void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
[[gnu::noinline]] void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
[[gnu::noinline]] void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
[[gnu::noinline]] void operator delete(void* p, const std::nothrow_t&) noexcept { std::free(p); }
[[gnu::noinline]] void operator delete[](void* p, const std::nothrow_t&) noexcept { std::free(p); }
[[gnu::noinline]] void operator delete(void* p) noexcept { std::free(p); }
[[gnu::noinline]] void operator delete[](void* p) noexcept { std::free(p); }
[[gnu::noinline]] void operator delete(void* p, std::size_t) noexcept { std::free(p); }
[[gnu::noinline]] void operator delete[](void* p, std::size_t) noexcept { std::free(p); }

#endif // RTAS_TESTS_CPU_ALLOC_COUNTER_HPP
