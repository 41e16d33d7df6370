// The instance set's moves (instance_move_checks.hpp) on the portable form: RTAS_DETAIL_NO_SSE2 turns the SSE2
// compare, store and growth off, as on a target without SSE2.
#define RTAS_DETAIL_NO_SSE2 1
#include "cpu/instance_move_checks.hpp"

#if defined(RTAS_DETAIL_ROWS_SSE2)
#  error "RTAS_DETAIL_NO_SSE2 must select the portable path"
#endif
