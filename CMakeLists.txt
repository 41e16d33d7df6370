cmake_minimum_required(VERSION 3.25)
project(rtas VERSION 0.1.0 DESCRIPTION "Header-only Vulkan ray-tracing acceleration-structure toolkit" LANGUAGES CXX)

option(RTAS_BUILD_TESTS "Build the rtas unit tests" ${PROJECT_IS_TOP_LEVEL})
option(RTAS_BUILD_EXAMPLES "Build the rtas examples" ${PROJECT_IS_TOP_LEVEL})
option(RTAS_BUILD_BENCH "Build the rtas benchmarks" ${PROJECT_IS_TOP_LEVEL})
option(RTAS_INSTALL "Generate the rtas install target" ${PROJECT_IS_TOP_LEVEL})
option(RTAS_WERROR "Treat warnings as errors in tests, examples and benchmarks" OFF)

# rtas::rtas links the Vulkan headers and nothing else: VulkanHeadersConfig (Vulkan-Headers' own package) when it is
# installed, else FindVulkan's Vulkan::Headers (which also wants the loader library to be present).
find_package(VulkanHeaders CONFIG QUIET)
if(NOT TARGET Vulkan::Headers)
  find_package(Vulkan REQUIRED)
endif()

add_library(rtas INTERFACE)
add_library(rtas::rtas ALIAS rtas)
target_compile_features(rtas INTERFACE cxx_std_20)
file(GLOB_RECURSE rtas_headers CONFIGURE_DEPENDS "${PROJECT_SOURCE_DIR}/include/rtas/*.hpp")
target_sources(rtas INTERFACE FILE_SET HEADERS BASE_DIRS "${PROJECT_SOURCE_DIR}/include" FILES ${rtas_headers})
target_link_libraries(rtas INTERFACE Vulkan::Headers)

if(RTAS_INSTALL)
  include(GNUInstallDirs)
  include(CMakePackageConfigHelpers)
  install(TARGETS rtas EXPORT rtasTargets FILE_SET HEADERS DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(DIRECTORY shaders/rtas DESTINATION ${CMAKE_INSTALL_DATADIR}/rtas/shaders)
  install(EXPORT rtasTargets NAMESPACE rtas:: DESTINATION ${CMAKE_INSTALL_DATADIR}/cmake/rtas)
  configure_package_config_file(cmake/rtasConfig.cmake.in "${PROJECT_BINARY_DIR}/rtasConfig.cmake"
    INSTALL_DESTINATION ${CMAKE_INSTALL_DATADIR}/cmake/rtas)
  write_basic_package_version_file("${PROJECT_BINARY_DIR}/rtasConfigVersion.cmake"
    COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
  install(FILES "${PROJECT_BINARY_DIR}/rtasConfig.cmake" "${PROJECT_BINARY_DIR}/rtasConfigVersion.cmake"
    DESTINATION ${CMAKE_INSTALL_DATADIR}/cmake/rtas)
endif()

if(RTAS_BUILD_TESTS OR RTAS_BUILD_EXAMPLES OR RTAS_BUILD_BENCH)
  include(cmake/rtas_dev.cmake)
  add_subdirectory(support)
endif()
if(RTAS_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(RTAS_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(RTAS_BUILD_BENCH)
  add_subdirectory(bench)
endif()
