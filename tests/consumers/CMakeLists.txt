# Consumption tests: a tiny project uses rtas by add_subdirectory, by FetchContent of the local tree, and by
# find_package against a fresh install prefix. Each configures, builds and runs the consumer in the build tree.
# consumer.one_tu builds the one-TU pattern (one explicit instantiation of the manager, extern template elsewhere)
# with an engine rtas_config.hpp found by config.hpp's __has_include hook.
set(consumer_args
  -DRTAS_SOURCE_DIR=${PROJECT_SOURCE_DIR}
  -DRTAS_BINARY_DIR=${PROJECT_BINARY_DIR}
  -DGENERATOR=${CMAKE_GENERATOR}
  -DCXX=${CMAKE_CXX_COMPILER})
foreach(mode IN ITEMS add_subdirectory fetchcontent find_package)
  add_test(NAME consumer.${mode}
    COMMAND ${CMAKE_COMMAND} ${consumer_args} -DCONSUMER_DIR=${CMAKE_CURRENT_SOURCE_DIR}/project -DMODE=${mode}
            -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/${mode} -P ${CMAKE_CURRENT_SOURCE_DIR}/run_consumer.cmake)
  set_tests_properties(consumer.${mode} PROPERTIES LABELS "cpu;consumer")
endforeach()
add_test(NAME consumer.one_tu
  COMMAND ${CMAKE_COMMAND} ${consumer_args} -DCONSUMER_DIR=${CMAKE_CURRENT_SOURCE_DIR}/one_tu -DMODE=add_subdirectory
          -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/one_tu -P ${CMAKE_CURRENT_SOURCE_DIR}/run_consumer.cmake)
set_tests_properties(consumer.one_tu PROPERTIES LABELS "cpu;consumer")
