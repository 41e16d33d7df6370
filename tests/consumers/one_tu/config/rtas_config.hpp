#ifndef ONE_TU_RTAS_CONFIG_HPP
#define ONE_TU_RTAS_CONFIG_HPP

// The engine's rtas configuration, found by config.hpp through __has_include(<rtas_config.hpp>): rtas's asserts go
// to the engine's counter instead of aborting.
#include <cstddef>

namespace one_tu {
inline std::size_t assert_failures = 0;
} // namespace one_tu

#define RTAS_ASSERT(cond, msg) ((cond) ? (void)0 : (void)++one_tu::assert_failures)

#endif // ONE_TU_RTAS_CONFIG_HPP
