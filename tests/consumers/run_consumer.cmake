# Script mode. Builds tests/consumers/project with rtas brought in by MODE, then runs it.
file(REMOVE_RECURSE "${WORK_DIR}")
file(MAKE_DIRECTORY "${WORK_DIR}")

function(run)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "command failed (${rc}): ${ARGN}\n${out}\n${err}")
  endif()
endfunction()

set(extra)
if(MODE STREQUAL "find_package")
  # A fresh install of this source tree into its own prefix.
  set(rtas_build "${WORK_DIR}/rtas-build")
  run(${CMAKE_COMMAND} -S "${RTAS_SOURCE_DIR}" -B "${rtas_build}" -G "${GENERATOR}" -DCMAKE_CXX_COMPILER=${CXX}
      -DRTAS_BUILD_TESTS=OFF -DRTAS_BUILD_EXAMPLES=OFF -DRTAS_BUILD_BENCH=OFF -DRTAS_INSTALL=ON)
  run(${CMAKE_COMMAND} --install "${rtas_build}" --prefix "${WORK_DIR}/prefix")
  foreach(f share/cmake/rtas/rtasConfigVersion.cmake share/rtas/shaders/rtas/shadows.glsl include/rtas/rtas.hpp
            include/rtas/vulkan/manager.hpp)
    if(NOT EXISTS "${WORK_DIR}/prefix/${f}")
      message(FATAL_ERROR "install did not write ${f}")
    endif()
  endforeach()
  set(extra "-DCMAKE_PREFIX_PATH=${WORK_DIR}/prefix")
endif()

run(${CMAKE_COMMAND} -S "${CONSUMER_DIR}" -B "${WORK_DIR}/build" -G "${GENERATOR}" -DCMAKE_CXX_COMPILER=${CXX}
    -DRTAS_MODE=${MODE} -DRTAS_SOURCE_DIR=${RTAS_SOURCE_DIR} ${extra})
run(${CMAKE_COMMAND} --build "${WORK_DIR}/build")
run("${WORK_DIR}/build/consumer")
message(STATUS "consumer via ${MODE}: built and ran")
