# CPU benchmarks (Google Benchmark from the system). Built only with RTAS_BUILD_BENCH; never run by ctest.
#   cmake --build <build> --target bench_packer bench_cache bench_instance_set   build them
#   cmake --build <build> --target bench_run                  run both (5 repetitions) and write
#                                                             <build>/bench/results/{*.json,*.csv}
find_package(benchmark REQUIRED)
find_package(Python3 COMPONENTS Interpreter)

set(rtas_benches bench_packer bench_cache bench_instance_set)
foreach(name IN LISTS rtas_benches)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE rtas::rtas benchmark::benchmark rtas_warnings)
  target_include_directories(${name} PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}")
endforeach()

set(RTAS_BENCH_REPETITIONS 5 CACHE STRING "Repetitions per benchmark for the bench_run target (median reported)")
set(results "${CMAKE_CURRENT_BINARY_DIR}/results")
set(run_cmds)
foreach(name IN LISTS rtas_benches)
  list(APPEND run_cmds
    COMMAND $<TARGET_FILE:${name}> --benchmark_repetitions=${RTAS_BENCH_REPETITIONS}
            --benchmark_report_aggregates_only=true --benchmark_out_format=json
            --benchmark_out=${results}/${name}.json)
  if(Python3_FOUND)
    list(APPEND run_cmds COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/bench_report.py
                                 ${results}/${name}.json ${results}/${name}.csv)
  endif()
endforeach()
# The GPU benchmark (batched vs per-mesh builds, TLAS update vs rebuild, compaction, instance order).
add_subdirectory(gpu)

add_custom_target(bench_run
  COMMAND ${CMAKE_COMMAND} -E make_directory ${results}
  ${run_cmds}
  DEPENDS ${rtas_benches}
  WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}
  COMMENT "Running the rtas CPU benchmarks into ${results}"
  USES_TERMINAL VERBATIM)
