/* Preloaded into the GPU tests under the asan preset (scripts/test builds it): dlclose does nothing, so the Vulkan
   loader's dlclose of the ICD and the validation layer at vkDestroyInstance leaves them mapped. LeakSanitizer
   reports at exit; for a library already unmapped it cannot name a frame (each shows as an offset into whatever
   is mapped there now), so a leak inside the driver or the layer could be neither suppressed by module nor told
   apart from one of ours. Nothing in rtas or the tests dlclose()s. */
int dlclose(void *handle) {
    (void)handle;
    return 0;
}
