// SPDX-License-Identifier: GPL-3.0-or-later
// Private to the core: USB (libusb, bulk endpoints) and HID (hidapi) transports.
#pragma once

#include <memory>
#include <string>

#include "microcap/source.h"

namespace microcap {

std::unique_ptr<Transport> open_usb_transport(const SourceUrl& url, std::string* error);
std::unique_ptr<Transport> open_hid_transport(const SourceUrl& url, std::string* error);

}  // namespace microcap
