# Builds arnac_step against the libtorch inside the installed torch wheel:
#   cmake -S examples/cpp -B build/cpp \
#     -DCMAKE_PREFIX_PATH="$(python -c 'import torch.utils; print(torch.utils.cmake_prefix_path)')"
#   cmake --build build/cpp
cmake_minimum_required(VERSION 3.18)
project(arnac_step LANGUAGES CXX)

find_package(Torch REQUIRED)

add_executable(arnac_step main.cpp)
target_link_libraries(arnac_step PRIVATE "${TORCH_LIBRARIES}")
set_property(TARGET arnac_step PROPERTY CXX_STANDARD 20)
