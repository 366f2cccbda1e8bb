// Makes the shared library importable as the Python module igev_ext._C.
// Importing it runs the static TORCH_LIBRARY registrations; it defines no
// Python functions of its own (the ops are reached through torch.ops.igev_ext).
#include <Python.h>

extern "C" {
PyObject* PyInit__C(void) {
  static struct PyModuleDef module_def = {PyModuleDef_HEAD_INIT, "_C", nullptr, -1, nullptr};
  return PyModule_Create(&module_def);
}
}
