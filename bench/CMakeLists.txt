# SPDX-License-Identifier: GPL-3.0-or-later
add_executable(bench_fk bench_fk.cpp)
target_link_libraries(bench_fk PRIVATE microcap_core benchmark::benchmark)
target_compile_definitions(bench_fk PRIVATE MICROCAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
