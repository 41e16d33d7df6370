#ifndef RTAS_VULKAN_MEMORY_HPP
#define RTAS_VULKAN_MEMORY_HPP

// Memory for acceleration structures, scratch and instance data: the allocator concept with its allocation and
// garbage types (rtas/vulkan/allocator.hpp) and the default allocator, block_allocator
// (rtas/vulkan/block_allocator.hpp). Include allocator.hpp alone to write code against the concept only.

#include "rtas/vulkan/allocator.hpp"
#include "rtas/vulkan/block_allocator.hpp"

#endif // RTAS_VULKAN_MEMORY_HPP
