cmake_minimum_required(VERSION 3.25)
project(rtas_one_tu_consumer LANGUAGES CXX)

# The one-TU pattern: rtas_manager.cpp compiles the manager's non-template members once (explicit instantiation);
# frame.cpp, like every other file that uses the manager, declares that instantiation extern. config/ holds the
# engine's rtas_config.hpp, which config.hpp finds by __has_include: its RTAS_ASSERT applies in every file whatever
# the include order.
add_subdirectory("${RTAS_SOURCE_DIR}" rtas)

add_executable(consumer main.cpp frame.cpp rtas_manager.cpp)
target_link_libraries(consumer PRIVATE rtas::rtas)
target_include_directories(consumer PRIVATE config)
set_source_files_properties(frame.cpp PROPERTIES COMPILE_DEFINITIONS RTAS_ONE_TU_EXTERN)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(consumer PRIVATE -Wall -Wextra -Wpedantic -Werror)
endif()
