// The one file that compiles the manager's non-template members: every other file declares the instantiation
// extern (see frame.cpp) and links against this one.
#include <rtas/vulkan/manager.hpp>

template class rtas::vk::basic_manager<>;
