#pragma once
// A thin C++ layer over one SQLite connection: cached prepared statements, typed binds and
// columns, BEGIN IMMEDIATE transactions. Not thread-safe: the Store serialises all use.
#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <unordered_map>

struct sqlite3;
struct sqlite3_stmt;

namespace rubble::service {

class SqliteError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// A blob to bind (text binds take std::string_view).
struct Blob {
  std::string_view bytes;
};
struct Null {};

class Query;

class Db {
 public:
  explicit Db(const std::string& path);
  ~Db();
  Db(const Db&) = delete;
  Db& operator=(const Db&) = delete;

  void exec(const char* sql);  // one or more statements, no results
  template <class... A>
  Query query(const char* sql, const A&... args);
  std::int64_t changes() const;
  std::int64_t pragma_int(const char* name);
  sqlite3* handle() const { return db_; }

 private:
  friend class Query;
  sqlite3_stmt* prepare(const char* sql);
  [[noreturn]] void fail(const std::string& what) const;
  sqlite3* db_ = nullptr;
  std::unordered_map<std::string, sqlite3_stmt*> cache_;
};

// A prepared statement in use: bind, step, read columns; reset on destruction.
class Query {
 public:
  Query(Db& db, sqlite3_stmt* s) : db_(&db), s_(s) {}
  Query(Query&& o) noexcept : db_(o.db_), s_(o.s_) { o.s_ = nullptr; }
  Query(const Query&) = delete;
  Query& operator=(const Query&) = delete;
  ~Query();

  void bind(int i, std::int64_t v);
  void bind(int i, int v) { bind(i, static_cast<std::int64_t>(v)); }
  void bind(int i, std::uint64_t v) { bind(i, static_cast<std::int64_t>(v)); }
  void bind(int i, double v);
  void bind(int i, std::string_view v);
  void bind(int i, const std::string& v) { bind(i, std::string_view(v)); }
  void bind(int i, const char* v) { bind(i, std::string_view(v)); }
  void bind(int i, Blob v);
  void bind(int i, Null);
  template <class T>
  void bind(int i, const std::optional<T>& v) {
    if (v) bind(i, *v);
    else bind(i, Null{});
  }

  bool step();   // true: a row is available
  void run();    // steps a statement that returns no rows

  bool is_null(int col) const;
  std::int64_t i64(int col) const;
  int i32(int col) const { return static_cast<int>(i64(col)); }
  double f64(int col) const;
  std::string text(int col) const;
  std::string blob(int col) const;

 private:
  Db* db_;
  sqlite3_stmt* s_;
};

template <class... A>
Query Db::query(const char* sql, const A&... args) {
  Query q(*this, prepare(sql));
  int i = 0;
  (q.bind(++i, args), ...);
  return q;
}

// BEGIN IMMEDIATE ... COMMIT; rolled back unless commit() was called.
class Transaction {
 public:
  explicit Transaction(Db& db);
  ~Transaction();
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;
  void commit();

 private:
  Db& db_;
  bool done_ = false;
};

}  // namespace rubble::service
