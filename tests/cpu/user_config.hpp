#ifndef RTAS_TESTS_CPU_USER_CONFIG_HPP
#define RTAS_TESTS_CPU_USER_CONFIG_HPP

// The engine config header of cpu.test_config, named by RTAS_USER_CONFIG on its command line: an RTAS_ASSERT that
// counts instead of aborting.
#include <cstddef>

namespace test {
inline std::size_t config_assert_failures = 0;
inline const char* config_assert_message = nullptr;
} // namespace test

#define RTAS_ASSERT(cond, msg) ((cond) ? (void)0 : (void)(++test::config_assert_failures, test::config_assert_message = (msg)))
#define RTAS_TEST_USER_CONFIG_READ 1

#endif // RTAS_TESTS_CPU_USER_CONFIG_HPP
