// config.hpp's hook: RTAS_USER_CONFIG (set for this executable in tests/CMakeLists.txt) names the engine's config
// header, which every rtas header reads first. Nothing is defined before the includes below, and doctest comes
// first: the engine's RTAS_ASSERT still applies, whatever the include order.
#include <doctest/doctest.h>

#include <string>
#include <utility>

#include "rtas/result.hpp"
#include "rtas/blas_cache.hpp"

#ifndef RTAS_TEST_USER_CONFIG_READ
#error "config.hpp did not read the header named by RTAS_USER_CONFIG"
#endif

TEST_CASE("RTAS_ASSERT comes from the config header named by RTAS_USER_CONFIG") {
    test::config_assert_failures = 0;
    rtas::result<int> r = 7;
    const rtas::error& e = r.error(); // misuse: asserts, answers "no error"
    CHECK(test::config_assert_failures == 1);
    CHECK(std::string(test::config_assert_message).find("error()") != std::string::npos);
    CHECK(e.code == rtas::errc::ok);
    CHECK(r.value() == 7);
}
