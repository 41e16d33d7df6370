// The harness itself: validation messages are caught, and an unexpected one fails the running test.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"

#include <algorithm>
#include <cstring>
#include <vector>

using namespace rtas_test;

TEST_CASE("the debug messenger catches a provoked validation error") {
    auto& c = gpu();
    const int before = validation_message_count();
    expect_validation expect("VUID-VkBufferCreateInfo-size-00912");
    VkBufferCreateInfo bci{VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO};
    bci.size = 0; // invalid: size must be greater than 0
    bci.usage = VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
    VkBuffer b = VK_NULL_HANDLE;
    VkResult r = vkCreateBuffer(c.device, &bci, nullptr, &b);
    if (r == VK_SUCCESS && b != VK_NULL_HANDLE) vkDestroyBuffer(c.device, b, nullptr);
    CHECK(expect.matched() == 1);
    CHECK(validation_message_count() == before); // swallowed by the expectation, not counted as a failure
}

namespace {
// Provokes VUID-VkBufferCreateInfo-size-00912 (a zero-sized buffer) with no expectation set.
void provoke_zero_size_buffer() {
    auto& c = gpu();
    VkBufferCreateInfo bci{VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO};
    bci.size = 0;
    bci.usage = VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
    VkBuffer b = VK_NULL_HANDLE;
    if (vkCreateBuffer(c.device, &bci, nullptr, &b) == VK_SUCCESS && b != VK_NULL_HANDLE) vkDestroyBuffer(c.device, b, nullptr);
}
} // namespace

// doctest::should_fail: this case passes only if it FAILS — proof that an unexpected validation message fails the
// test it happens in. The message is counted as deliberate, so the process still reports zero unexpected ones.
TEST_CASE("an unexpected validation message fails the running test" * doctest::should_fail()) {
    deliberate_validation_failure scope;
    provoke_zero_size_buffer();
    CHECK(scope.count() == 1);
}
