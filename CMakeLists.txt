# Library build of the igev_ext ops for C++ users: a shared library that
# registers the ops with the dispatcher when loaded, e.g.
#   torch.ops.load_library("build/libigev_ext.so")   (Python), or
#   dlopen / link it and call c10::Dispatcher for "igev_ext::gwc_volume" (C++).
#
#   cmake -S . -B build -DCMAKE_PREFIX_PATH="$(python3 -c 'import torch; print(torch.utils.cmake_prefix_path)')"
#   cmake --build build -j
# Add -DIGEV_EXT_WITH_CUDA=ON (and -DCMAKE_CUDA_ARCHITECTURES=90) for the CUDA kernels.
# The Python package is built by setup.py; this build leaves out its module stub.
cmake_minimum_required(VERSION 3.18)
project(igev_ext LANGUAGES CXX)

option(IGEV_EXT_WITH_CUDA "Build the CUDA kernels" OFF)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

if(IGEV_EXT_WITH_CUDA)
  if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES)
    set(CMAKE_CUDA_ARCHITECTURES 90)
  endif()
  set(CMAKE_CUDA_STANDARD 20)
  enable_language(CUDA)
endif()

find_package(Torch REQUIRED)
find_package(OpenMP REQUIRED COMPONENTS CXX)

file(GLOB IGEV_EXT_SOURCES CONFIGURE_DEPENDS csrc/*.cpp csrc/cpu/*.cpp)
# The op fronts (each declares its own schemas: no list here to extend) and the CPU kernels, without
# the Python module stub (csrc/python_module.cpp: setup.py's build only).
list(REMOVE_ITEM IGEV_EXT_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/csrc/python_module.cpp)
if(IGEV_EXT_WITH_CUDA)
  file(GLOB IGEV_EXT_CUDA_SOURCES CONFIGURE_DEPENDS csrc/cuda/*.cu)
  list(APPEND IGEV_EXT_SOURCES ${IGEV_EXT_CUDA_SOURCES})
endif()

add_library(igev_ext SHARED ${IGEV_EXT_SOURCES})
target_link_libraries(igev_ext PRIVATE ${TORCH_LIBRARIES} OpenMP::OpenMP_CXX)
target_compile_options(igev_ext PRIVATE $<$<COMPILE_LANGUAGE:CXX>:-O3> $<$<COMPILE_LANGUAGE:CUDA>:-O3 -lineinfo>)
if(IGEV_EXT_WITH_CUDA)
  target_compile_definitions(igev_ext PRIVATE IGEV_EXT_WITH_CUDA=1)
endif()

install(TARGETS igev_ext LIBRARY DESTINATION lib)
