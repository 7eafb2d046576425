//! Loopback HTTP mock of the Gemini `generateContent` REST API.
