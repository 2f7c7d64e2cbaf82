// A word-level tokenizer for robot instructions: lower-cases, splits on anything that is not a
// letter or a digit, and maps words to ids from a vocabulary built from the task set. Id 0 is
// padding and id 1 the unknown word. The vocabulary is saved with the model (as JSON).
#pragma once

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cctype>
#include <map>
#include <string>
#include <vector>

#include "lvla/core/error.hpp"

namespace lvla {

class WordTokenizer {
 public:
  static constexpr int kPad = 0;
  static constexpr int kUnknown = 1;

  WordTokenizer() : words_{"<pad>", "<unk>"} { rebuild_index(); }

  /// \brief Builds a vocabulary from instructions (words sorted, so it is order independent).
  static WordTokenizer build(const std::vector<std::string>& texts) {
    std::vector<std::string> all;
    for (const std::string& t : texts)
      for (std::string& w : split(t)) all.push_back(std::move(w));
    std::sort(all.begin(), all.end());
    all.erase(std::unique(all.begin(), all.end()), all.end());
    WordTokenizer tok;
    for (std::string& w : all) tok.words_.push_back(std::move(w));
    tok.rebuild_index();
    return tok;
  }

  /// \brief Lower-cased words of `text`.
  static std::vector<std::string> split(const std::string& text) {
    std::vector<std::string> out;
    std::string cur;
    for (char ch : text) {
      const unsigned char c = static_cast<unsigned char>(ch);
      if (std::isalnum(c)) {
        cur.push_back(static_cast<char>(std::tolower(c)));
      } else if (!cur.empty()) {
        out.push_back(cur);
        cur.clear();
      }
    }
    if (!cur.empty()) out.push_back(cur);
    return out;
  }

  /// \brief Ids of `text`, truncated or padded to `max_len`; valid[i] = 1 for real tokens.
  /// An empty instruction yields one unknown token so every sample has a text token.
  void encode(const std::string& text, int max_len, std::vector<int>& ids,
              std::vector<unsigned char>& valid) const {
    LVLA_CHECK(max_len > 0, "WordTokenizer::encode: max_len must be > 0, got ", max_len);
    ids.assign(static_cast<std::size_t>(max_len), kPad);
    valid.assign(static_cast<std::size_t>(max_len), 0);
    std::vector<std::string> words = split(text);
    if (words.empty()) words.push_back("<unk>");
    const std::size_t n = std::min(words.size(), static_cast<std::size_t>(max_len));
    for (std::size_t i = 0; i < n; ++i) {
      auto it = index_.find(words[i]);
      ids[i] = it == index_.end() ? kUnknown : it->second;
      valid[i] = 1;
    }
  }

  int size() const { return static_cast<int>(words_.size()); }
  const std::vector<std::string>& words() const { return words_; }

  std::string to_json() const { return nlohmann::json(words_).dump(); }
  static WordTokenizer from_json(const std::string& text) {
    nlohmann::json j;
    try {
      j = nlohmann::json::parse(text);
    } catch (const std::exception& e) {
      throw Error(detail::cat("WordTokenizer: vocabulary is not valid JSON: ", e.what()));
    }
    LVLA_CHECK(j.is_array() && j.size() >= 2, "WordTokenizer: vocabulary must be a JSON array of >= 2 words");
    WordTokenizer tok;
    tok.words_.clear();
    for (const auto& w : j) {
      LVLA_CHECK(w.is_string(), "WordTokenizer: vocabulary entries must be strings");
      tok.words_.push_back(w.get<std::string>());
    }
    LVLA_CHECK(tok.words_[0] == "<pad>" && tok.words_[1] == "<unk>",
               "WordTokenizer: vocabulary must start with <pad>, <unk>");
    tok.rebuild_index();
    LVLA_CHECK(tok.index_.size() == tok.words_.size(), "WordTokenizer: the vocabulary lists a word twice (",
               tok.words_.size() - tok.index_.size(), " duplicate(s)); ids would be ambiguous");
    return tok;
  }

 private:
  void rebuild_index() {
    index_.clear();
    for (std::size_t i = 0; i < words_.size(); ++i) index_[words_[i]] = static_cast<int>(i);
  }
  std::vector<std::string> words_;
  std::map<std::string, int> index_;
};

}  // namespace lvla
