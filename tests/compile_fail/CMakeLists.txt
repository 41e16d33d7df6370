# Compile-fail tests: each probe is built at ctest time and must FAIL to compile with one error line naming the
# concept; its control build (RTAS_CONTROL, the same code with a correct type) must compile. Label cpu.
foreach(probe IN ITEMS wrong_mesh:rtas::mesh_type wrong_capture_mesh:rtas::mesh_type
                        wrong_draw_context:rtas::draw_context_type
                        single_pass_draw_context:rtas::draw_context_type
                        draw_context_bad_transform:rtas::transform_source
                        draw_context_bad_mesh:rtas::mesh_type)
  # name:concept, split at the first colon only (the concept's own "::" stays).
  string(FIND "${probe}" ":" colon)
  string(SUBSTRING "${probe}" 0 ${colon} name)
  math(EXPR after "${colon} + 1")
  string(SUBSTRING "${probe}" ${after} -1 concept)
  # The probe: never part of `all`; only the ctest below builds it.
  add_executable(rtas_compile_fail_${name} EXCLUDE_FROM_ALL ${name}.cpp)
  target_link_libraries(rtas_compile_fail_${name} PRIVATE rtas::rtas)
  # The control: built normally, so a broken include path fails the build, not the test.
  add_executable(rtas_compile_fail_${name}_control ${name}.cpp)
  target_link_libraries(rtas_compile_fail_${name}_control PRIVATE rtas::rtas rtas_warnings)
  target_compile_definitions(rtas_compile_fail_${name}_control PRIVATE RTAS_CONTROL)
  add_test(NAME compile_fail.${name}
    COMMAND "${CMAKE_COMMAND}" -DBUILD_DIR=${CMAKE_BINARY_DIR} -DTARGET=rtas_compile_fail_${name}
            "-DEXPECT=${concept}" -DCONFIG=$<CONFIG> -P ${CMAKE_CURRENT_SOURCE_DIR}/expect_compile_failure.cmake)
  set_tests_properties(compile_fail.${name} PROPERTIES LABELS cpu)
endforeach()
