# Consumption tests: a tiny project uses rtas by add_subdirectory, by FetchContent of the local tree, and by
# find_package against a fresh install prefix. Each configures, builds and runs the consumer in the build tree.
set(consumer_args
  -DRTAS_SOURCE_DIR=${PROJECT_SOURCE_DIR}
  -DRTAS_BINARY_DIR=${PROJECT_BINARY_DIR}
  -DCONSUMER_DIR=${CMAKE_CURRENT_SOURCE_DIR}/project
  -DGENERATOR=${CMAKE_GENERATOR}
  -DCXX=${CMAKE_CXX_COMPILER})
foreach(mode IN ITEMS add_subdirectory fetchcontent find_package)
  add_test(NAME consumer.${mode}
    COMMAND ${CMAKE_COMMAND} ${consumer_args} -DMODE=${mode} -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/${mode}
            -P ${CMAKE_CURRENT_SOURCE_DIR}/run_consumer.cmake)
  set_tests_properties(consumer.${mode} PROPERTIES LABELS "cpu;consumer")
endforeach()
