#include "rubble/net/token_file.hpp"

#include <fstream>
#include <iterator>

#include <fmt/format.h>

namespace rubble {

namespace {

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f'; }

}  // namespace

std::string token_problem(const std::string& token) {
  if (token.empty()) return "it holds no token";
  if (token.size() > kMaxTokenBytes)
    return fmt::format("the token is {} bytes long, more than the limit of {} bytes", token.size(), kMaxTokenBytes);
  for (std::size_t i = 0; i < token.size(); ++i) {
    const auto c = static_cast<unsigned char>(token[i]);
    if (c < 0x21 || c > 0x7e)
      return fmt::format("byte {} of the token is 0x{:02x} ({}); a token is one word of printable ASCII "
                         "(0x21..0x7e), on one line",
                         i + 1, c, is_space(static_cast<char>(c)) ? "white space or a line break inside the token" : "not printable ASCII");
  }
  return {};
}

std::string read_token_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw TokenFileError(fmt::format("cannot read the token file {}", path));
  std::string s;
  // Read at most a little more than the limit: a huge file is refused without loading it.
  s.resize(kMaxTokenBytes + 64);
  in.read(s.data(), static_cast<std::streamsize>(s.size()));
  s.resize(static_cast<std::size_t>(in.gcount()));
  const bool more = in.peek() != std::ifstream::traits_type::eof();
  if (in.bad()) throw TokenFileError(fmt::format("cannot read the token file {}", path));
  std::size_t begin = 0, end = s.size();
  while (begin < end && is_space(s[begin])) ++begin;
  while (end > begin && is_space(s[end - 1])) --end;
  const std::string token = s.substr(begin, end - begin);
  if (more)
    throw TokenFileError(fmt::format("the token file {} is larger than {} bytes: it is not a token file", path,
                                     kMaxTokenBytes + 64));
  const std::string problem = token_problem(token);
  if (!problem.empty()) throw TokenFileError(fmt::format("the token file {} is not usable: {}", path, problem));
  return token;
}

}  // namespace rubble
