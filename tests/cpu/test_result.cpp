// result.hpp: errc and its std::error_category, errc_from_vk, make_error / make_vk_error, result<T>, result<void>.
// result<T>::value() on an error is a programmer error (asserted) and is not exercised here.
#include <doctest/doctest.h>

#include <iterator>
#include <memory>
#include <set>
#include <string>
#include <system_error>
#include <type_traits>
#include <utility>

#include "rtas/result.hpp"

namespace {
constexpr rtas::errc all_errc[] = {
    rtas::errc::ok,
    rtas::errc::invalid_argument,
    rtas::errc::non_finite_transform,
    rtas::errc::out_of_range,
    rtas::errc::capacity_exceeded,
    rtas::errc::not_found,
    rtas::errc::stale_handle,
    rtas::errc::not_ready,
    rtas::errc::missing_extension,
    rtas::errc::missing_feature,
    rtas::errc::unsupported,
    rtas::errc::update_not_allowed,
    rtas::errc::out_of_host_memory,
    rtas::errc::out_of_device_memory,
    rtas::errc::vulkan_error,
    rtas::errc::out_of_order,
    rtas::errc::slot_in_use,
    rtas::errc::device_lost,
};
constexpr const char* unknown_message = "unknown rtas error";

struct point {
    int x = 0, y = 0;
};
} // namespace

static_assert(std::is_error_code_enum_v<rtas::errc>);
static_assert(std::is_same_v<rtas::result<int>::value_type, int>);
static_assert(std::is_move_constructible_v<rtas::result<std::unique_ptr<int>>>);
static_assert(!std::is_copy_constructible_v<rtas::result<std::unique_ptr<int>>>);

TEST_CASE("errc converts to std::error_code in the \"rtas\" category") {
    const std::error_code ec = rtas::errc::not_found; // implicit: is_error_code_enum
    CHECK(ec.value() == int(rtas::errc::not_found));
    CHECK(&ec.category() == &rtas::error_category());
    CHECK(std::string(ec.category().name()) == "rtas");
    CHECK(ec == rtas::errc::not_found);
    CHECK(ec != rtas::errc::stale_handle);
    CHECK(ec.message() == "not found");
    CHECK(static_cast<bool>(ec));
    CHECK(rtas::make_error_code(rtas::errc::stale_handle) == std::error_code(rtas::errc::stale_handle));
    // ok is value 0: an error_code that tests false.
    const std::error_code ok = rtas::errc::ok;
    CHECK_FALSE(static_cast<bool>(ok));
    CHECK(ok.value() == 0);
    // One category object for the whole program.
    CHECK(&rtas::error_category() == &rtas::make_error_code(rtas::errc::vulkan_error).category());
}

TEST_CASE("every errc has its own non-empty message; values outside the enum get the fallback") {
    std::set<std::string> seen;
    for (rtas::errc e : all_errc) {
        const std::string m = rtas::make_error_code(e).message();
        CAPTURE(int(e));
        CAPTURE(m);
        CHECK_FALSE(m.empty());
        CHECK(m != unknown_message);
        CHECK(m == rtas::error_category().message(int(e)));
        CHECK(seen.insert(m).second); // distinct from every other errc
    }
    CHECK(seen.size() == std::size(all_errc));
    CHECK(int(all_errc[std::size(all_errc) - 1]) == int(std::size(all_errc)) - 1); // the list covers the enum
    CHECK(rtas::error_category().message(int(std::size(all_errc))) == unknown_message);
    CHECK(rtas::error_category().message(-1) == unknown_message);
}

TEST_CASE("errc_from_vk maps each known VkResult and sends the rest to vulkan_error") {
    static_assert(rtas::errc_from_vk(VK_SUCCESS) == rtas::errc::ok); // constexpr
    CHECK(rtas::errc_from_vk(VK_SUCCESS) == rtas::errc::ok);
    CHECK(rtas::errc_from_vk(VK_ERROR_OUT_OF_HOST_MEMORY) == rtas::errc::out_of_host_memory);
    CHECK(rtas::errc_from_vk(VK_ERROR_OUT_OF_DEVICE_MEMORY) == rtas::errc::out_of_device_memory);
    // Allocation refusals that clear up when memory is freed: retried as out of memory.
    CHECK(rtas::errc_from_vk(VK_ERROR_FRAGMENTATION) == rtas::errc::out_of_device_memory);
    CHECK(rtas::errc_from_vk(VK_ERROR_TOO_MANY_OBJECTS) == rtas::errc::out_of_device_memory);
    CHECK(rtas::errc_from_vk(VK_ERROR_EXTENSION_NOT_PRESENT) == rtas::errc::missing_extension);
    CHECK(rtas::errc_from_vk(VK_ERROR_FEATURE_NOT_PRESENT) == rtas::errc::missing_feature);
    // A lost device has its own code: nothing retries it.
    CHECK(rtas::errc_from_vk(VK_ERROR_DEVICE_LOST) == rtas::errc::device_lost);
    CHECK(rtas::failure_kind_of(rtas::errc_from_vk(VK_ERROR_DEVICE_LOST)) == rtas::failure_kind::fatal);
    // The default.
    CHECK(rtas::errc_from_vk(VK_ERROR_INITIALIZATION_FAILED) == rtas::errc::vulkan_error);
    CHECK(rtas::errc_from_vk(VK_ERROR_UNKNOWN) == rtas::errc::vulkan_error);
    CHECK(rtas::errc_from_vk(VK_TIMEOUT) == rtas::errc::vulkan_error);
}

TEST_CASE("make_error and make_vk_error fill every field") {
    const rtas::error a = rtas::make_error(rtas::errc::out_of_range, "custom index 0x1000000 needs 25 bits");
    CHECK(a.code == rtas::errc::out_of_range);
    CHECK(a.vk_result == VK_SUCCESS);
    CHECK(a.message == "custom index 0x1000000 needs 25 bits");
    CHECK(a.error_code() == rtas::errc::out_of_range);

    const rtas::error b = rtas::make_error(rtas::errc::unsupported, "no compaction", VK_ERROR_FEATURE_NOT_PRESENT);
    CHECK(b.code == rtas::errc::unsupported); // the given code, not one derived from vk
    CHECK(b.vk_result == VK_ERROR_FEATURE_NOT_PRESENT);
    CHECK(b.message == "no compaction");

    const rtas::error c = rtas::make_vk_error(VK_ERROR_OUT_OF_DEVICE_MEMORY, "vkCreateBuffer");
    CHECK(c.code == rtas::errc::out_of_device_memory);
    CHECK(c.vk_result == VK_ERROR_OUT_OF_DEVICE_MEMORY);
    CHECK(c.message == "vkCreateBuffer");
    CHECK(c.error_code() == rtas::errc::out_of_device_memory);

    const rtas::error d = rtas::make_vk_error(VK_ERROR_DEVICE_LOST, "vkQueueSubmit");
    CHECK(d.code == rtas::errc::device_lost);
    CHECK(d.vk_result == VK_ERROR_DEVICE_LOST);
    const rtas::error u = rtas::make_vk_error(VK_ERROR_UNKNOWN, "vkCreateQueryPool");
    CHECK(u.code == rtas::errc::vulkan_error);
    CHECK(u.vk_result == VK_ERROR_UNKNOWN);

    const rtas::error none{};
    CHECK(none.code == rtas::errc::ok);
    CHECK(none.vk_result == VK_SUCCESS);
    CHECK(none.message.empty());
}

TEST_CASE("result<T> holding a value") {
    rtas::result<int> r = 42;
    CHECK(r.has_value());
    CHECK(static_cast<bool>(r));
    CHECK(r.value() == 42);
    CHECK(*r == 42);
    CHECK(r.code() == rtas::errc::ok);
    CHECK(r.vk_result() == VK_SUCCESS);
    r.value() = 7; // mutable access
    CHECK(*r == 7);

    const int three = 3;
    const rtas::result<int> cr = three; // from const T&
    CHECK(cr.has_value());
    CHECK(cr.value() == 3);
    CHECK(*cr == 3);

    rtas::result<point> p = point{1, 2};
    REQUIRE(p);
    CHECK(p->x == 1);
    CHECK(p->y == 2);
    p->y = 5;
    CHECK(p.value().y == 5);
    const rtas::result<point>& cp = p;
    CHECK(cp->y == 5);
    CHECK((*cp).x == 1);
}

TEST_CASE("result<T> holding an error") {
    const rtas::result<int> r = rtas::make_vk_error(VK_ERROR_OUT_OF_HOST_MEMORY, "vkAllocateMemory failed");
    CHECK_FALSE(r.has_value());
    CHECK_FALSE(static_cast<bool>(r));
    CHECK(r.code() == rtas::errc::out_of_host_memory);
    CHECK(r.vk_result() == VK_ERROR_OUT_OF_HOST_MEMORY);
    CHECK(r.error().code == rtas::errc::out_of_host_memory);
    CHECK(r.error().message == "vkAllocateMemory failed");
    CHECK(r.error().error_code() == rtas::errc::out_of_host_memory);

    rtas::result<point> p = rtas::make_error(rtas::errc::not_found, "no such mesh");
    CHECK_FALSE(p);
    CHECK(p.code() == rtas::errc::not_found);
    CHECK(p.vk_result() == VK_SUCCESS);
    // The error moves out of an rvalue result.
    rtas::error e = std::move(p).error();
    CHECK(e.code == rtas::errc::not_found);
    CHECK(e.message == "no such mesh");
}

TEST_CASE("result<T> with a move-only T") {
    rtas::result<std::unique_ptr<int>> r = std::make_unique<int>(9);
    REQUIRE(r);
    CHECK(*r.value() == 9);
    CHECK(**r == 9);
    CHECK(r->get() != nullptr);
    rtas::result<std::unique_ptr<int>> moved = std::move(r); // the result itself moves
    REQUIRE(moved);
    std::unique_ptr<int> out = std::move(moved).value(); // the value moves out
    REQUIRE(out);
    CHECK(*out == 9);
    CHECK(moved.value() == nullptr); // moved-from, still a value
    // Dereferencing an rvalue result moves too: std::move(*create(...)) and *std::move(r) compile for move-only T.
    auto make = [] { return rtas::result<std::unique_ptr<int>>(std::make_unique<int>(4)); };
    std::unique_ptr<int> from_prvalue = std::move(*make());
    REQUIRE(from_prvalue);
    CHECK(*from_prvalue == 4);
    rtas::result<std::unique_ptr<int>> named = std::make_unique<int>(5);
    std::unique_ptr<int> from_xvalue = *std::move(named);
    REQUIRE(from_xvalue);
    CHECK(*from_xvalue == 5);
    static_assert(std::is_same_v<decltype(*std::declval<rtas::result<std::unique_ptr<int>>>()), std::unique_ptr<int>&&>);

    rtas::result<std::unique_ptr<int>> bad = rtas::make_error(rtas::errc::capacity_exceeded, "full");
    CHECK_FALSE(bad);
    CHECK(bad.code() == rtas::errc::capacity_exceeded);
    CHECK(bad.error().message == "full");
}

TEST_CASE("result<T> made in place: the value is constructed from the arguments, never moved in") {
    struct pinned { // neither copyable nor movable: only an in-place construction compiles
        int a;
        std::string b;
        pinned(int x, std::string y) : a(x), b(std::move(y)) {}
        pinned(const pinned&) = delete;
        pinned& operator=(const pinned&) = delete;
    };
    const rtas::result<pinned> r(std::in_place, 4, "four");
    REQUIRE(r);
    CHECK(r->a == 4);
    CHECK(r->b == "four");
    const rtas::result<std::string> empty(std::in_place); // value-initialised
    REQUIRE(empty);
    CHECK(empty->empty());
    static_assert(!std::is_convertible_v<std::in_place_t, rtas::result<int>>, "the in-place constructor is explicit");
}

TEST_CASE("result<void>: default ok, or an error") {
    const rtas::result<void> ok;
    CHECK(ok.has_value());
    CHECK(static_cast<bool>(ok));
    CHECK(ok.code() == rtas::errc::ok);
    CHECK(ok.vk_result() == VK_SUCCESS);
    CHECK(ok.error().code == rtas::errc::ok);
    CHECK(ok.error().message.empty());

    const rtas::result<void> braces = {}; // how functions return success
    CHECK(braces.has_value());

    const rtas::result<void> bad = rtas::make_vk_error(VK_ERROR_EXTENSION_NOT_PRESENT, "VK_KHR_acceleration_structure");
    CHECK_FALSE(bad.has_value());
    CHECK_FALSE(static_cast<bool>(bad));
    CHECK(bad.code() == rtas::errc::missing_extension);
    CHECK(bad.vk_result() == VK_ERROR_EXTENSION_NOT_PRESENT);
    CHECK(bad.error().message == "VK_KHR_acceleration_structure");

    rtas::result<void> stale = rtas::make_error(rtas::errc::stale_handle, "touch: stale handle");
    CHECK_FALSE(stale);
    CHECK(stale.code() == rtas::errc::stale_handle);
    CHECK(stale.vk_result() == VK_SUCCESS);
    rtas::error e = std::move(stale).error();
    CHECK(e.code == rtas::errc::stale_handle);
    CHECK(e.message == "touch: stale handle");
}
