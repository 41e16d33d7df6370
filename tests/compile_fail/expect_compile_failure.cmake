# ctest-time check (script mode): building TARGET in BUILD_DIR must FAIL, the output must contain EXPECT (the
# concept's name) on exactly one compiler error line (one readable line, no cascade).
# Arguments: -DBUILD_DIR=... -DTARGET=... -DEXPECT=... [-DCONFIG=...]
set(cfg)
if(CONFIG)
  set(cfg --config "${CONFIG}")
endif()
execute_process(COMMAND "${CMAKE_COMMAND}" --build "${BUILD_DIR}" --target "${TARGET}" ${cfg}
  RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
set(all "${out}${err}")
if(rc EQUAL 0)
  message(FATAL_ERROR "${TARGET} compiled, but it must not:\n${all}")
endif()
string(FIND "${all}" "${EXPECT}" at)
if(at EQUAL -1)
  message(FATAL_ERROR "${TARGET} failed, but the message does not name '${EXPECT}':\n${all}")
endif()
string(REGEX MATCHALL "[^\n]*error[^\n]*" errors "${all}")
list(FILTER errors INCLUDE REGEX "(: error:|: error C[0-9]+|: fatal error)")
list(LENGTH errors n)
if(NOT n EQUAL 1)
  message(FATAL_ERROR "${TARGET}: expected exactly one compiler error line, got ${n}:\n${all}")
endif()
# The error line itself names it (a name found only in the compiler's notes does not tell the user).
string(FIND "${errors}" "${EXPECT}" on_line)
if(on_line EQUAL -1)
  message(FATAL_ERROR "${TARGET}: the error line does not name '${EXPECT}':\n${errors}")
endif()
message(STATUS "${TARGET} failed as expected: ${errors}")
