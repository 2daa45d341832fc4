#pragma once
// Text that came from the server (names, errors, progress phases) or from anywhere else the
// caller does not control, made safe to print on a terminal or write to a log line: one helper
// for the client and the worker.
#include <cstddef>
#include <string>
#include <string_view>

namespace rubble::net {

// `text` with every byte that a terminal could act on, or that is not UTF-8, written as \xNN
// (upper-case hex): control bytes 0x00..0x1f and 0x7f, the C1 controls U+0080..U+009F (as
// their two bytes), and every byte that is not part of a well-formed UTF-8 sequence
// (overlong forms, surrogates and code points above U+10FFFF included). Everything else,
// backslashes included, is kept as it is, so printable(printable(x)) == printable(x).
std::string printable(std::string_view text);

// `text` cut to at most `max_bytes` bytes without splitting a UTF-8 sequence (and, for text
// that went through printable(), without splitting a \xNN escape).
std::string clip_utf8(std::string_view text, std::size_t max_bytes);

}  // namespace rubble::net
