// Programmer errors that rtas catches with RTAS_ASSERT, proved with an RTAS_ASSERT that counts instead of aborting
// (the engine may route RTAS_ASSERT anywhere, config.hpp): each misuse is reported, and what rtas does with the
// assert compiled out is defined behaviour, never a crash.
#include <cstddef>

namespace test {
inline std::size_t assert_failures = 0;
} // namespace test
#define RTAS_ASSERT(cond, msg) ((cond) ? (void)0 : (void)++test::assert_failures)

#include <doctest/doctest.h>

#include <string>
#include <utility>

#include "rtas/result.hpp"

TEST_CASE("result<T>::error() on a value asserts and answers a static 'no error', never null") {
    test::assert_failures = 0;
    rtas::result<int> r = 42;
    const rtas::error& e = r.error();
    CHECK(test::assert_failures == 1);
    CHECK(e.code == rtas::errc::ok);
    CHECK(e.message == "no error");
    rtas::error moved = std::move(r).error();
    CHECK(test::assert_failures == 2);
    CHECK(moved.code == rtas::errc::ok);
    CHECK(r.value() == 42); // the value is untouched
    // An error still moves out whole.
    rtas::result<int> bad = rtas::make_error(rtas::errc::not_found, "gone");
    CHECK(std::move(bad).error().message == "gone");
    CHECK(test::assert_failures == 2);
}
