// One libFuzzer target: the harness LVLA_FUZZ_TARGET of harnesses.hpp (set by tests/fuzz/CMakeLists.txt).
#include "harnesses.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  lvla_fuzz::LVLA_FUZZ_TARGET(data, size);  // loaded or refused: both fine
  return 0;
}
