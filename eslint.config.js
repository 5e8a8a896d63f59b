// ESLint flat config for the browser app: plain ES modules in static/js, run in the
// browser with no build step (vendored libraries under static/vendor are not linted).
// Run by the README's test command: `npm ci` then `npx eslint static/js`.
import js from "@eslint/js";
import globals from "globals";

export default [
  { ignores: ["static/vendor/**", "node_modules/**"] },
  {
    files: ["static/js/**/*.js"],
    languageOptions: {
      ecmaVersion: "latest",
      sourceType: "module",
      globals: { ...globals.browser },
    },
    rules: {
      ...js.configs.recommended.rules,
      "no-unused-vars": ["error", { args: "after-used", caughtErrors: "all" }],
      "no-implicit-globals": "error",
      "no-shadow": "error",
      "no-var": "error",
      "prefer-const": "error",
      eqeqeq: ["error", "smart"],
      "no-eval": "error",
      "no-implied-eval": "error",
      "no-new-func": "error",
      "no-restricted-syntax": [
        "error",
        {
          selector: "Literal[value=/^\\s*(#[0-9a-fA-F]{3,8}|rgba?\\(.*\\))\\s*$/]",
          message: "colours live in static/app.css (:root custom properties); read them with colour() from palette.js",
        },
      ],
      "no-restricted-properties": [
        "error",
        { property: "innerHTML", message: "build DOM with el() from dom.js: user text must never become markup" },
      ],
    },
  },
];
