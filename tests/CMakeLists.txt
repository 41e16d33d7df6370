# One doctest executable per test file. tests/cpu/test_*.cpp run on the CPU alone (label cpu);
# tests/gpu/test_*.cpp build real acceleration structures on lavapipe under validation (label gpu).
option(RTAS_BUILD_GPU_TESTS "Build the GPU tests (lavapipe, validation layers)" ON)
find_package(doctest REQUIRED)

add_library(rtas_doctest_main STATIC support/doctest_main.cpp)
target_link_libraries(rtas_doctest_main PUBLIC doctest::doctest rtas::rtas rtas_warnings)
target_include_directories(rtas_doctest_main PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}")

# Every public header compiles alone, twice in a row (its include guard, named RTAS_<PATH>_HPP, works), under the
# project's warnings: one generated translation unit per header, built into an object library. A header that is
# not self-contained breaks the build.
foreach(header IN LISTS rtas_headers)
  file(RELATIVE_PATH rel "${PROJECT_SOURCE_DIR}/include" "${header}")
  string(REGEX REPLACE "^rtas/" "" guard "${rel}")
  string(REGEX REPLACE "[/.]" "_" guard "${guard}")
  string(TOUPPER "RTAS_${guard}" guard)
  string(MAKE_C_IDENTIFIER "${rel}" stem)
  set(tu "${CMAKE_CURRENT_BINARY_DIR}/header_alone/${stem}.cpp")
  file(CONFIGURE OUTPUT "${tu}" CONTENT "#include <${rel}>\n#include <${rel}>\n#ifndef ${guard}\n#error \"${rel}: include guard must be ${guard}\"\n#endif\n")
  list(APPEND header_alone_sources "${tu}")
endforeach()
add_library(rtas_header_alone OBJECT ${header_alone_sources})
target_link_libraries(rtas_header_alone PRIVATE rtas::rtas rtas_warnings)

file(GLOB cpu_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/cpu/test_*.cpp")
file(GLOB gpu_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/gpu/test_*.cpp")

foreach(src IN LISTS cpu_tests)
  get_filename_component(name "${src}" NAME_WE)
  add_executable(cpu_${name} "${src}")
  target_link_libraries(cpu_${name} PRIVATE rtas_doctest_main)
  add_test(NAME cpu.${name} COMMAND cpu_${name})
  set_tests_properties(cpu.${name} PROPERTIES LABELS cpu)
endforeach()
# docs/ARCHITECTURE.md's layer diagram lists exactly the headers under include/rtas.
add_test(NAME docs.layers COMMAND "${PROJECT_SOURCE_DIR}/scripts/check-layers")
set_tests_properties(docs.layers PROPERTIES LABELS cpu)

# config.hpp's RTAS_USER_CONFIG hook: this test's RTAS_ASSERT comes from the header it names, nothing else.
target_compile_definitions(cpu_test_config PRIVATE [[RTAS_USER_CONFIG="cpu/user_config.hpp"]])

if(RTAS_BUILD_GPU_TESTS)
  # The GPU fixture: instance with validation (synchronization validation on), lavapipe device, debug messenger
  # that fails the current test on any message (the bootstrap is rtas_vk_support's). Loads Vulkan through volk.
  add_library(rtas_gpu_fixture STATIC support/gpu_fixture.cpp support/volk_impl.cpp support/test_geometry.cpp)
  target_link_libraries(rtas_gpu_fixture PUBLIC doctest::doctest rtas::rtas rtas_vk_support rtas_warnings ${CMAKE_DL_LIBS})
  target_include_directories(rtas_gpu_fixture PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}")
  target_compile_definitions(rtas_gpu_fixture PUBLIC VK_NO_PROTOTYPES)
  # Test code uses the `VkFoo x{VK_STRUCTURE_TYPE_FOO}` idiom; the library headers themselves stay clean of it.
  target_compile_options(rtas_gpu_fixture PUBLIC $<$<CXX_COMPILER_ID:GNU,Clang>:-Wno-missing-field-initializers>)
  # The tracer's two paths: ray query (trace.comp) and a ray-tracing pipeline (devices without ray query).
  rtas_embed_shaders(rtas_gpu_fixture ${CMAKE_CURRENT_SOURCE_DIR}/support/trace.comp
    ${CMAKE_CURRENT_SOURCE_DIR}/support/trace.rgen ${CMAKE_CURRENT_SOURCE_DIR}/support/trace.rmiss
    ${CMAKE_CURRENT_SOURCE_DIR}/support/trace.rchit ${CMAKE_CURRENT_SOURCE_DIR}/support/trace.rahit)

  # gpu.<test>.nvsim: every GPU test once more on lavapipe made to look like the NVIDIA H100/H200 by a layer below
  # validation (tests/nvsim): no ray query (rays go through the pipeline), its scratch and shader-binding-table
  # alignments, compaction that shrinks, split memory types. A simulation of those properties, not of the machine.
  # Linux only (the layer's manifests and XDG_DATA_HOME lookup).
  if(CMAKE_SYSTEM_NAME STREQUAL "Linux")
    add_subdirectory(nvsim)
  endif()

  foreach(src IN LISTS gpu_tests)
    get_filename_component(name "${src}" NAME_WE)
    add_executable(gpu_${name} "${src}")
    target_link_libraries(gpu_${name} PRIVATE rtas_gpu_fixture)
    # A test's own compute shaders: tests/gpu/<test name>*.comp, embedded as <file>_comp arrays.
    file(GLOB test_shaders CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/gpu/${name}*.comp")
    if(test_shaders)
      rtas_embed_shaders(gpu_${name} ${test_shaders})
    endif()
    add_test(NAME gpu.${name} COMMAND gpu_${name})
    set_tests_properties(gpu.${name} PROPERTIES LABELS gpu SKIP_RETURN_CODE 77
      ENVIRONMENT "VK_DRIVER_FILES=${RTAS_LVP_ICD};VK_ICD_FILENAMES=${RTAS_LVP_ICD}")
    # Once more with rays traced by the ray-tracing pipeline, the only path on devices without ray query (the
    # NVIDIA machine): lavapipe has both, so the pipeline tracer is checked here against the same CPU references.
    # A test traces when it names the fixture's tracer or the scenario helper that owns tracers (scn::frame_traces).
    file(STRINGS "${src}" uses_tracer REGEX "tracer[ >]|frame_traces")
    if(uses_tracer)
      add_test(NAME gpu.${name}.pipeline COMMAND gpu_${name})
      set_tests_properties(gpu.${name}.pipeline PROPERTIES LABELS gpu SKIP_RETURN_CODE 77
        ENVIRONMENT "VK_DRIVER_FILES=${RTAS_LVP_ICD};VK_ICD_FILENAMES=${RTAS_LVP_ICD};RTAS_TEST_TRACE=pipeline")
    endif()
    if(TARGET rtas_nvsim_layer)
      add_test(NAME gpu.${name}.nvsim COMMAND gpu_${name})
      set_tests_properties(gpu.${name}.nvsim PROPERTIES LABELS gpu SKIP_RETURN_CODE 77
        ENVIRONMENT "VK_DRIVER_FILES=${RTAS_LVP_ICD};VK_ICD_FILENAMES=${RTAS_LVP_ICD};${RTAS_NVSIM_ENVIRONMENT}")
      # The layer is a runtime dependency ctest cannot see: build it with the test executables.
      add_dependencies(gpu_${name} rtas_nvsim_layer)
    endif()
  endforeach()

  # The guard of the .nvsim entries fails when the layer is not there: their environment with the meta layer
  # disabled must make the fixture refuse the plain lavapipe device. (Two dots: the asan preset's filter skips it.)
  if(TARGET rtas_nvsim_layer)
    add_test(NAME gpu.nvsim.guard COMMAND gpu_test_smoke)
    set_tests_properties(gpu.nvsim.guard PROPERTIES LABELS gpu SKIP_RETURN_CODE 77 # no lavapipe outside CI: skip
      ENVIRONMENT "VK_DRIVER_FILES=${RTAS_LVP_ICD};VK_ICD_FILENAMES=${RTAS_LVP_ICD};${RTAS_NVSIM_ENVIRONMENT};RTAS_NVSIM_DISABLE=1"
      PASS_REGULAR_EXPRESSION "rtas_test: FAIL: RTAS_EXPECT_NVSIM=1 but the device is not the simulated NVIDIA one")
  endif()

  # test_demo_shadows renders the streaming-shadows demo's scene through the demo's own passes
  # (examples/common/shadow_*.hpp and their shaders), so the demo and its test share one render path.
  find_package(glm REQUIRED CONFIG)
  target_link_libraries(gpu_test_demo_shadows PRIVATE glm::glm)
  target_include_directories(gpu_test_demo_shadows PRIVATE "${PROJECT_SOURCE_DIR}/examples")
  rtas_embed_shaders(gpu_test_demo_shadows "${PROJECT_SOURCE_DIR}/examples/shaders/render.comp"
    "${PROJECT_SOURCE_DIR}/examples/shaders/csm.comp")
endif()

if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/compile_fail/CMakeLists.txt")
  add_subdirectory(compile_fail)
endif()
add_subdirectory(consumers)
