// SPDX-License-Identifier: GPL-3.0-or-later
// Placeholder until the USB and HID transports land (being written now): both refuse clearly.
#include "usb_hid.h"

namespace microcap {

std::unique_ptr<Transport> open_usb_transport(const SourceUrl& url, std::string* error) {
  if (error) *error = url.text + ": USB sources are not supported by this build yet";
  return nullptr;
}

std::unique_ptr<Transport> open_hid_transport(const SourceUrl& url, std::string* error) {
  if (error) *error = url.text + ": HID sources are not supported by this build yet";
  return nullptr;
}

}  // namespace microcap
