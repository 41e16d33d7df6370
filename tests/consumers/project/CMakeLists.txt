cmake_minimum_required(VERSION 3.25)
project(rtas_consumer LANGUAGES CXX)

if(RTAS_MODE STREQUAL "add_subdirectory")
  add_subdirectory("${RTAS_SOURCE_DIR}" rtas)
elseif(RTAS_MODE STREQUAL "fetchcontent")
  include(FetchContent)
  FetchContent_Declare(rtas SOURCE_DIR "${RTAS_SOURCE_DIR}")
  FetchContent_MakeAvailable(rtas)
elseif(RTAS_MODE STREQUAL "find_package")
  find_package(rtas 0.1 CONFIG REQUIRED)
else()
  message(FATAL_ERROR "RTAS_MODE must be add_subdirectory, fetchcontent or find_package")
endif()

# rtas must not build its own tests or examples when it is not the top-level project.
if(TARGET rtas_warnings OR TARGET rtas_doctest_main)
  message(FATAL_ERROR "rtas built its development targets inside a consumer")
endif()

add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE rtas::rtas)
