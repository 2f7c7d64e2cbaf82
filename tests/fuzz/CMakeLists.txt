# Fuzzing of every loader (docs/reliability.md). The harnesses (harnesses.hpp) are replayed over
# the committed corpus by the normal test suite with any compiler (fuzz.replay); with
# LVLA_BUILD_FUZZERS=ON and clang, each also becomes a libFuzzer target lvla_fuzz_<name> built with
# AddressSanitizer and UndefinedBehaviorSanitizer (scripts/fuzz.sh runs them).
set(LVLA_FUZZ_TARGETS safetensors params config checkpoint adapters replay tokenizer learner_state snapshot)
if(LVLA_HAVE_SIM)
  list(APPEND LVLA_FUZZ_TARGETS hdf5)
endif()

add_executable(lvla_fuzz_corpus replay_main.cpp)
target_link_libraries(lvla_fuzz_corpus PRIVATE lvla::lvla lvla_dev_flags)
if(LVLA_HAVE_SIM)
  target_link_libraries(lvla_fuzz_corpus PRIVATE lvla::sim)
  target_compile_definitions(lvla_fuzz_corpus PRIVATE LVLA_FUZZ_HAVE_SIM)
endif()
add_test(NAME fuzz.replay COMMAND lvla_fuzz_corpus ${CMAKE_CURRENT_SOURCE_DIR}/corpus)

if(LVLA_BUILD_FUZZERS)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "LVLA_BUILD_FUZZERS needs clang (libFuzzer): configure with -DCMAKE_CXX_COMPILER=clang++-14")
  endif()
  foreach(t IN LISTS LVLA_FUZZ_TARGETS)
    add_executable(lvla_fuzz_${t} fuzz_main.cpp)
    target_compile_definitions(lvla_fuzz_${t} PRIVATE LVLA_FUZZ_TARGET=${t})
    target_compile_options(lvla_fuzz_${t} PRIVATE -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined -g -O1)
    target_link_options(lvla_fuzz_${t} PRIVATE -fsanitize=fuzzer,address,undefined)
    target_link_libraries(lvla_fuzz_${t} PRIVATE lvla::lvla)
    if(t STREQUAL "hdf5")
      target_link_libraries(lvla_fuzz_${t} PRIVATE lvla::sim)
      target_compile_definitions(lvla_fuzz_${t} PRIVATE LVLA_FUZZ_HAVE_SIM)
    endif()
  endforeach()
endif()
