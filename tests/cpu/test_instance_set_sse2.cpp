// The instance set's moves (instance_move_checks.hpp) on the SSE2 form: RTAS_DETAIL_NO_AVX2 leaves the AVX2-compiled
// pass out, so the whole-frame move runs on SSE2 even where the CPU has AVX2 (test_instance_set.cpp takes the AVX2
// pass there, test_instance_set_portable.cpp the portable one).
#define RTAS_DETAIL_NO_AVX2 1
#include "cpu/instance_move_checks.hpp"

#if defined(RTAS_DETAIL_ROWS_AVX2)
#  error "RTAS_DETAIL_NO_AVX2 must leave the AVX2 pass out"
#endif
